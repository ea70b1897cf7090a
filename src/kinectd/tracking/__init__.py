"""A per-sensor skeleton tracker from RGB + depth (MediaPipe BlazePose, optional extra).

Build one per sensor::

    from kinectd.tracking.blazepose import BlazePoseTracker
    from kinectd.tracking.tracker import SkeletonFromRgbd

    tracker = SkeletonFromRgbd(BlazePoseTracker(), calibration, time.perf_counter)
    skeleton = tracker.process(frame.rgb, frame.depth_mm, frame.player_index)

``BlazePoseTracker()`` raises :class:`~kinectd.tracking.blazepose.TrackerUnavailableError`
(with the install command) when the ``tracker`` extra is missing. Only
kinectd.tracking.blazepose imports mediapipe; the other modules are pure. docs/tracker.md
has the mapping, the lifting rule and the measured accuracy and cost.
"""
