"""Robot and scene assets of vptorch (URDF), installed as the package ``vptorch.models``.

This folder is the one source: ``pyproject.toml`` maps it to ``vptorch.models`` so that the
wheel ships it; :func:`vptorch.kinematics.model_path` finds a file in it.
"""
