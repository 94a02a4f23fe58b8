"""Helpers shared by the tests and the benchmarks: synthetic clips and detections, mocap truth,
scores against it, and the command line run as a user runs it.

Nothing here is imported by ``import mosculp``: the modules load only when named
(``from mosculp.testing.synthetic import synth_detections``).

- :mod:`~mosculp.testing.data`: where the shared material (``../shared/data``) lives; work
  folders made from its clips.
- :mod:`~mosculp.testing.clips`: small synthetic videos in any container, rotation and EXIF
  patches, truncated copies.
- :mod:`~mosculp.testing.cli`: ``mosculp`` in a subprocess and its one-line errors.
- :mod:`~mosculp.testing.synthetic`: BlazePose-like detections from mocap, with known truth.
- :mod:`~mosculp.testing.mocap`: 2D keypoints of mocap through a known camera (the fit's input).
- :mod:`~mosculp.testing.mocap_clips`: Anny retargeted to mocap (a known body to render).
- :mod:`~mosculp.testing.fit_metrics`: MPJPE, PA-MPJPE, acceleration error, foot sliding.
- :mod:`~mosculp.testing.coco`: PCK of the BlazePose stage against COCO labels.
"""
