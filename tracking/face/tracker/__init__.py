"""The Candide-3 face tracker: head pose and animation units from one calibrated camera or several.

Analysis by synthesis in the line of Ahlberg's active model: each frame's image is warped into
the model's shape-free texture and compared with the face's own appearance, and the head pose,
the animation units and each view's lighting are those that make the two agree (robust
Gauss-Newton with analytic Jacobians, coarse to fine, warm-started by a motion prediction).

Modules, each importing only those above it:

- :mod:`~tracking.face.tracker.texture`: the shape-free texture samples (frontal grid on the mesh)
- :mod:`~tracking.face.tracker.geometry`: the model at the samples (bases, normals, trust), head pose
- :mod:`~tracking.face.tracker.projection`: projection of the samples and its Jacobians
- :mod:`~tracking.face.tracker.image`: a frame's grey pyramid with gradients, sampled at pixels
- :mod:`~tracking.face.tracker.photometric`: the lighting model and robust weights
- :mod:`~tracking.face.tracker.appearance`: the albedo reference, refined online
- :mod:`~tracking.face.tracker.visibility`: self-occlusion (the nose hiding the far cheek)
- :mod:`~tracking.face.tracker.solver`: one frame's fit over all views
- :mod:`~tracking.face.tracker.lost`: confidence and the lost-track test
- :mod:`~tracking.face.tracker.shaped`: one person's model at the take's metric scale
- :mod:`~tracking.face.tracker.eyes`, :mod:`~tracking.face.tracker.initialise`: the first pose from
  the eigenface detector's box
- :mod:`~tracking.face.tracker.overlay`: the fitted mesh drawn on frames
- :mod:`~tracking.face.tracker.tracker`: the per-frame state machine (search, track, lose, find again)
- :mod:`~tracking.face.tracker.driver`: :func:`~tracking.face.tracker.driver.track_face` over a take
"""
