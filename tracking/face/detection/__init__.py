"""Finding faces in images and video with eigenfaces.

What a caller uses: :func:`tracking.face.detection.detect.detect` (one image) and
:func:`tracking.face.detection.follow.follow_faces` (the frames of one video, faces kept through weak
frames), both returning :class:`~tracking.face.detection.detect.Detection` boxes; the shipped model is
:func:`tracking.face.detection.modelfile.load_default`. The modules import one way, from the model
and its pieces up to detection, then training on top (see docs/CONTRACTS.md).
"""
