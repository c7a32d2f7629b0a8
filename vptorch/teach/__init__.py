"""The teaching studio: a person directs policy search by via-points, from a web page.

:class:`TeachingSession` (task-agnostic: policy, via-points, undo/redo, learning in the
background, a log that replays exactly), task adapters (:class:`LetterTeaching`,
:class:`InsertionTeaching`, :class:`ObstacleTeaching`: a mixture a teacher steers), the HTTP
layer (:func:`serve`) and the arm's 3-D scene (:mod:`vptorch.teach.scene`, viser). A task of
one's own implements :class:`TeachingTask` (:mod:`vptorch.teach.task`); the checks of the
page's requests that the adapters share are in :mod:`vptorch.teach.requests`.
``python train/teach.py letters`` (or ``insertion``, ``obstacle``) starts it all.
"""

from .letters import LetterTeaching
from .obstacle import ObstacleTeaching
from .server import StudioServer, serve
from .session import TeachingSession
from .task import TeachingError, TeachingTask

__all__ = ["InsertionTeaching", "LetterTeaching", "ObstacleTeaching", "StudioServer",
           "TeachingError", "TeachingSession", "TeachingTask", "serve"]


def __getattr__(name: str):
    # The arm's adapter loads MuJoCo and the kinematics: only when it is asked for.
    if name == "InsertionTeaching":
        from .insertion import InsertionTeaching

        return InsertionTeaching
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
