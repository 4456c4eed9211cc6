"""Synthetic training and test data: the skinned body (``videomocap.body``) on CMU motion,
seen by user-like cameras (``cameras``), rendered on the CPU (``render``: moderngl/EGL),
through sensor models (``sensor``), annotated (``sample``); one clip at a time (``clip``) or
as a data set (``scripts/build_synth.py``)."""
