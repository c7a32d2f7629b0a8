"""Tasks: letter writing (:mod:`.letters`), peg insertion in MuJoCo (:mod:`.insertion`), two
with two solutions (:mod:`.obstacle`, :mod:`.gaps`), a torchrl adapter (:mod:`.episodic`), and
offscreen pictures (:mod:`.render`).

Each is imported on first use: MuJoCo and torchrl take seconds to load, and a user of the
letters task needs neither.
"""

from importlib import import_module

_LAZY = {
    "BoxGeometry": ".insertion",
    "EpisodicEnv": ".episodic",
    "GapsTask": ".gaps",
    "InsertionTask": ".insertion",
    "LetterTask": ".letters",
    "ObstacleTask": ".obstacle",
    "Rasterizer": ".raster",
    "context_features": ".letters",
    "render_insertion": ".render",
    "render_scene": ".render",
    "word_strokes": ".letters",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
