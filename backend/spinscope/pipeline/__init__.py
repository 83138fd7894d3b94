"""The measurement pipeline: capture → detections → 3D flight → spin per segment.

Each stage is its own module and a pure function over arrays where it can be:
``detection`` (the detector interface and registry), ``classical`` (the
baseline detector), ``stereo`` (triangulation, markers on the sphere),
``trajectory`` (outliers, UKF + RTS smoothing, bounce), ``spin`` (axis, rate,
direction), ``flight`` (the pipeline's own aerodynamic model), ``result``
(result.json) and ``analyze`` (the orchestration).

The pipeline never imports the simulator.
"""
