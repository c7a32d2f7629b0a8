"""Tasks: letter writing (:mod:`.letters`)."""

from .letters import LetterTask, Rasterizer, context_features, word_strokes

__all__ = ["LetterTask", "Rasterizer", "context_features", "word_strokes"]
