"""Warp start-up and device selection."""

from __future__ import annotations

import logging

import warp as wp

_initialised = False


def init_warp(quiet: bool = True) -> None:
    """Initialise Warp once (kernel cache in Warp's default location)."""
    global _initialised
    if not _initialised:
        if quiet:
            wp.config.log_level = logging.WARNING
        wp.init()
        _initialised = True


def resolve_device(name: str | None) -> str:
    """Return a Warp device alias ('cpu', 'cuda:0', ...), with a clear error if unavailable."""
    init_warp()
    name = name or "cpu"
    try:
        return str(wp.get_device(name))
    except Exception as exc:  # warp raises a bare RuntimeError/ValueError
        available = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {name!r} is not available (available: {available})") from exc
