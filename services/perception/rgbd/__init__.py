"""RGB-D perception: a colour + aligned-depth camera and a 2D pose model on the CPU.

Pipeline per frame (:class:`~.pipeline.RgbdPipeline`, timed per stage for ``hcbf bench perception``)::

    device      RgbdFrame: RGB uint8 (H, W, 3), depth in m (H, W; 0/NaN = none), intrinsics,
                capture stamp (wall clock)           RealSense | OpenCV device | recording
    check       wrong size, empty, mismatched depth / intrinsics -> FrameError (counted,
                nothing published for that frame); NaN depth = holes (not an error)
    pose        BlazePose (MediaPipe, optional extra ``pose``) -> 33 landmarks, pixels
    deproject   patch median / low percentile -> camera frame (services.perception.deproject),
                mapped to the canonical keypoints, implausible bones dropped,
                then -> base frame with the eye-on-base extrinsic (hcbf calibrate)
    track       constant-velocity Kalman per keypoint (services.perception.tracking)
    read()      keypoints predicted to the publish time -> body-part spheres (body_model)

Modules: ``frame`` (the frame and its check), ``devices`` (where frames come from),
``pipeline`` (pose -> deproject -> track -> spheres). The ``rgbd`` body-part source that runs
them in a capture thread is ``services.perception.sources.rgbd``.
"""
