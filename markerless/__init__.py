"""markerless: offline markerless face and body motion capture.

Video from calibrated cameras in; a glTF 2.0 file with skeleton and facial morph-target
keyframes out. This package is the application layer (CLI, pipeline, synthetic renderer,
evaluation); the stages are the top-level packages ``capture``, ``calibration``,
``tracking`` and ``retarget``.

Importing this package is cheap: no torch, OpenCV or mrcal until a command needs them.
"""

__version__ = "0.1.0"
