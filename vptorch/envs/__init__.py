"""Tasks: letter writing (:mod:`.letters`), peg insertion in MuJoCo (:mod:`.insertion`), and a
torchrl adapter for either (:mod:`.episodic`)."""

from .episodic import EpisodicEnv
from .insertion import BoxGeometry, InsertionTask
from .letters import LetterTask, Rasterizer, context_features, word_strokes

__all__ = [
    "BoxGeometry",
    "EpisodicEnv",
    "InsertionTask",
    "LetterTask",
    "Rasterizer",
    "context_features",
    "word_strokes",
]
