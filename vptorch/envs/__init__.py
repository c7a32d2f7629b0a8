"""Tasks: letter writing (:mod:`.letters`), peg insertion in MuJoCo (:mod:`.insertion`), and a
torchrl adapter for either (:mod:`.episodic`), and offscreen pictures (:mod:`.render`)."""

from .episodic import EpisodicEnv
from .insertion import BoxGeometry, InsertionTask
from .letters import LetterTask, Rasterizer, context_features, word_strokes
from .render import render_scene

__all__ = [
    "BoxGeometry",
    "EpisodicEnv",
    "InsertionTask",
    "LetterTask",
    "Rasterizer",
    "context_features",
    "render_scene",
    "word_strokes",
]
