"""Domains that plug into the ASQ core: each gives features, a task phrase and a pool."""

from __future__ import annotations

from .base import Environment, get_environment, register

__all__ = ["Environment", "get_environment", "register"]
