"""Synthetic takes with exact ground truth: virtual rigs, meshes, a software renderer, boards.

Modules: ``mesh`` (textured meshes), ``raster`` (the renderer), ``lens`` (exact distortion),
``noise`` (sensor noise, motion blur), ``virtual_rig`` (camera rigs), ``boards`` (calibration
board poses and frames); ``face``, ``body``, ``walk`` and ``scene`` build the other scenes.
"""
