"""Fitting a skeleton to observations (DESIGN.md "fitting/").

``segmentation``: the person in a depth frame (floor plane, background model, connected
components, tracking), numpy/scipy only. ``depth``: the articulated capsule-body fitter for
depth point clouds (the only module here that imports open3d).
"""
