"""Temporal Predictive Coding (Nguyen et al., ICML 2021) for model-based RL from pixels.

``tpc_core`` never imports the app. Heavy modules load lazily: ``import tpc_core`` is cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["load_agent", "make_config", "make_env"]

if TYPE_CHECKING:  # pragma: no cover
    from .checkpoint import load_agent
    from .config import make_config
    from .envs import make_env


def __getattr__(name: str) -> Any:
    if name == "load_agent":
        from .checkpoint import load_agent

        return load_agent
    if name == "make_config":
        from .config import make_config

        return make_config
    if name == "make_env":
        from .envs import make_env

        return make_env
    raise AttributeError(name)
