"""lipcap: from 60 Hz multi-camera face capture to synthesised 3D lip motion.

The ``lipcap`` package holds what the stages share: the command line, the
file formats handed between stages (mesh sequences, phone labels, the rig
calibration), atomic writes, the parallel executor and the end-to-end
pipeline. Each stage lives in its own top-level package (``capture``,
``registration``, ``manifold``, ``synthesis``, ``viewer``, ``sample_rigs``).
"""

from lipcap.errors import LipcapError

__all__ = ["LipcapError", "__version__"]
__version__ = "0.1.0"
