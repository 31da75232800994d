"""Checks shared by the replay tests: a ``replay.html`` is self-contained, and what its animation holds."""

from __future__ import annotations

import base64
import json
import re


def assert_self_contained(html: str) -> None:
    """No network references (external scripts, styles, images or fetches); the drawing commands are inline."""
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", html, re.I)
    assert not re.search(r"""<script[^>]*\bsrc\s*=""", html, re.I)
    assert not re.search(r"""fetch\(\s*["']https?://""", html, re.I)
    assert html.count('fetch("data:application/octet-binary;base64,') > 10


def commands(html: str) -> list[dict]:
    """The meshcat commands the page replays (msgpack, inline as base64)."""
    import umsgpack

    return [umsgpack.unpackb(base64.b64decode(b))
            for b in re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', html)]


def tracks(html: str) -> dict[str, dict[str, dict]]:
    """The animation: node path -> track name (``.position``, ``.visible``...) -> track (``keys``: time, value)."""
    anim = next(c for c in commands(html) if c["type"] == "set_animation")
    return {a["path"]: {t["name"]: t for t in a["clip"]["tracks"]} for a in anim["animations"]}


def hud(html: str) -> dict:
    """The HUD's data (status, reasons, times... per frame)."""
    return json.loads(re.search(r"var R = (\{.*?\});\n", html).group(1))
