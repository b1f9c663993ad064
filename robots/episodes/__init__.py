"""Where a robot meets perception: the episodes the server and every benchmark drive.

An episode owns a robot (simulated or real) and the perception behind it, validates its own
actions and plans its own pushes; its results are the dataclasses of `robots.episodes.types`.

- `segmentation`: observe -> parts -> planned pushes -> push -> track (`SimEpisode` on the
  pybullet robot, `RobotEpisode` on any `robots.protocol.Robot`);
- `recognition`: the object in the hand, the particle filter, the viewpoint planner;
- `synthetic`: robot-free episodes of both kinds (the paper's ideal observation model), for
  fast service tests.

Importing this package imports no simulator: the registry and the scene checks below are
what the server needs in its own process.
"""

from __future__ import annotations

from robots.episodes.protocol import RecognitionEpisode, SegmentationEpisode
from robots.episodes.scenes import check_scene

#: the robot names of `nudge serve --robot` -> the episode factory, per kind of session
SEGMENTATION_EPISODES = {
    "sim": "robots.episodes.segmentation:SimEpisode",
    "synthetic": "robots.episodes.synthetic:SyntheticEpisode",
}
RECOGNITION_EPISODES = {
    "sim": "robots.episodes.recognition:RecognitionEpisode",
    "synthetic": "robots.episodes.synthetic:SyntheticRecognitionEpisode",
}

__all__ = ["RECOGNITION_EPISODES", "SEGMENTATION_EPISODES", "RecognitionEpisode",
           "SegmentationEpisode", "check_scene"]
