"""Watching the robot (issue #9): a controller's rollout in the stair task, fed frame by frame to Newton's viewers.

* :mod:`dbee.viewing.frames` runs a controller and hands each 50 Hz control step, as a :class:`Frame`,
  to the sinks; :class:`Scene` says what is being shown (model, worlds, their bodies, asset and terrain).
* :mod:`dbee.viewing.usd` writes an animated USD stage through ``newton.viewer.ViewerUSD``: the robot
  asset and the terrain are *referenced*, the bodies carry xform time samples, rotor thrust is drawn as
  time-sampled arrows.
* :mod:`dbee.viewing.recording` records with ``newton.viewer.ViewerFile`` and replays the recording.
* :mod:`dbee.viewing.browser` serves the rollout live in the browser with ``newton.viewer.ViewerViser``.
* :mod:`dbee.viewing.rerun_log` records a Rerun ``.rrd`` file with ``newton.viewer.ViewerRerun`` (bodies,
  terrain, thrust, pitch/thrust/power series), optionally also served live; ``read_rrd`` reads one back.
* :mod:`dbee.viewing.clip` renders a GIF without a GPU (matplotlib, painter's algorithm) for the docs.
"""

from dbee.viewing.frames import Frame, Scene, Sink, make_scene, run

__all__ = ["Frame", "Scene", "Sink", "make_scene", "run"]
