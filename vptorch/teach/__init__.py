"""The teaching studio: a person directs policy search by via-points, from a web page.

:class:`TeachingSession` (task-agnostic: policy, via-points, undo/redo, learning in the
background, a log that replays exactly), task adapters (:class:`LetterTeaching`), and the
HTTP layer (:func:`serve`). ``python train/teach.py letters`` starts it all.
"""

from .letters import LetterTeaching
from .server import StudioServer, serve
from .session import TeachingError, TeachingSession, TeachingTask

__all__ = ["LetterTeaching", "StudioServer", "TeachingError", "TeachingSession", "TeachingTask",
           "serve"]
