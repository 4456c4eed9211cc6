"""videomocap: motion capture from video or depth to CMU-convention Acclaim ASF/AMC and BVH."""

from __future__ import annotations

__version__ = "0.1.0"
