"""Sessions and the perception-action loop: one asyncio task per session, one robot for all.

- `base`: what both kinds share (mode, the stop latch, proposals and state versions, pages,
  starting the robot, the loop);
- `segmentation`, `recognition`: the two kinds;
- `manager`: all sessions, the compute worker, the store;
- `robot`: the robot lease (one session holds the robot at a time);
- `errors`: the domain errors, mapped to HTTP at the app's edge.
"""

from server.sessions.base import Proposal, Session
from server.sessions.errors import Refused, RobotError, RobotRefused
from server.sessions.manager import SessionManager
from server.sessions.recognition import RecognitionSession
from server.sessions.segmentation import SegmentationSession

__all__ = ["Proposal", "RecognitionSession", "Refused", "RobotError", "RobotRefused",
           "SegmentationSession", "Session", "SessionManager"]
