"""A meshcat window that records the scene in this process and writes it as one self-contained HTML page.

meshcat's own window sends every command to a meshcat server it starts as a subprocess (ZeroMQ, packing
with the pure-Python ``umsgpack``) and asks that server for the static page at the end. A replay is only
ever written to a file, so :class:`SceneRecorder` keeps what the server would keep, here: the scene tree,
each node with its object, its properties (in order; a new object clears them), its transform and its
animation, every command packed once with the compiled ``msgpack``. :meth:`SceneRecorder.get_scene` gives
the page: meshcat's viewer script (``main.min.js`` from the installed meshcat) inline, the viewer created in
``#meshcat-pane``, then one inline ``fetch("data:application/octet-binary;base64,...")`` per recorded
command, walking the tree depth first in insertion order (a node's object, its properties, its transform,
its animation), which is the order meshcat's server replays a scene to a new browser in.

Use it as the window of a visualizer: ``meshcat.Visualizer(window=SceneRecorder())``.
"""

from __future__ import annotations

import base64
from pathlib import Path

try:
    import msgpack
except ImportError:  # the viewer extra is not installed (planner.viz.meshcat_writer says how to install it)
    msgpack = None

from planner.core.errors import InvalidSetting, InvalidType

#: the commands that change the scene tree (others are refused: a recorder has no browser to ask)
SCENE_COMMANDS = ("set_object", "set_transform", "set_property", "set_animation", "delete")


class _Node(dict):
    """One node of the scene tree: children by name, and the packed commands that define the node."""

    __slots__ = ("object", "properties", "transform", "animation")

    def __init__(self):
        super().__init__()
        self.object: bytes | None = None
        self.properties: list[bytes] = []
        self.transform: bytes | None = None
        self.animation: bytes | None = None

    def child(self, name: str) -> _Node:
        if name not in self:
            self[name] = _Node()
        return self[name]

    def walk(self):
        yield self
        for node in self.values():
            yield from node.walk()


def _ext(obj):
    """msgpack's form of meshcat's typed arrays (``umsgpack.Ext``: a code and the array's bytes)."""
    code, data = getattr(obj, "type", None), getattr(obj, "data", None)
    if isinstance(code, int) and isinstance(data, (bytes, bytearray)):
        return msgpack.ExtType(code, bytes(data))
    raise InvalidType(f"cannot pack {type(obj).__name__} for meshcat")


def pack(command_data: dict) -> bytes:
    """One lowered meshcat command as the bytes its viewer reads (msgpack, typed arrays as extensions)."""
    return msgpack.packb(command_data, default=_ext, use_bin_type=True)


def viewer_script() -> str:
    """meshcat's viewer bundle, ``viewer/dist/main.min.js`` of the installed meshcat package."""
    import meshcat  # the viewer extra, imported where a page is written

    return (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")


#: the viewer's page around the bundle and the commands (the HUD, :mod:`planner.viz.hud`, finds its
#: ``var viewer = ...`` line and ``</body>``)
PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>MeshCat</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{script}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
</script>
</body>
</html>
"""

#: one inline drawing command of the page
COMMAND = ('fetch("data:application/octet-binary;base64,{data}")'
           ".then(r => r.arrayBuffer()).then(b => viewer.handle_command_bytearray(new Uint8Array(b)));\n")


class SceneRecorder:
    """A meshcat window (what :class:`meshcat.Visualizer` sends its commands to) that records the scene tree.

    Attributes:
        n_commands: commands received.
    """

    web_url = None  # no server: nothing to open in a browser while recording

    def __init__(self):
        self.tree = _Node()
        self.n_commands = 0

    def send(self, command) -> None:
        """Record one meshcat command (``SetObject``, ``SetTransform``, ``SetProperty``, ``SetAnimation``,
        ``Delete``) as meshcat's server would keep it."""
        data = command.lower()
        kind = data["type"]
        if kind not in SCENE_COMMANDS:
            raise InvalidSetting(f"a scene recorder records scene commands only, not {kind!r}")
        names = [p for p in str(data["path"]).split("/") if p]
        self.n_commands += 1
        if kind == "delete":
            if not names:
                self.tree = _Node()
                return
            parent = self._node(names[:-1])
            parent.pop(names[-1], None)
            return
        node, packed = self._node(names), pack(data)
        if kind == "set_object":
            node.object, node.properties = packed, []
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_transform":
            node.transform = packed
        else:
            node.animation = packed

    def _node(self, names) -> _Node:
        node = self.tree
        for name in names:
            node = node.child(name)
        return node

    def packed_commands(self) -> list[bytes]:
        """The recorded scene as the commands that rebuild it, in replay order (module docstring)."""
        out: list[bytes] = []
        for node in self.tree.walk():
            out += [node.object] if node.object is not None else []
            out += node.properties
            out += [c for c in (node.transform, node.animation) if c is not None]
        return out

    def get_scene(self) -> str:
        """The self-contained static page of the recorded scene (what ``Visualizer.static_html`` returns)."""
        commands = "".join(COMMAND.format(data=base64.b64encode(c).decode("ascii"))
                           for c in self.packed_commands())
        return PAGE.format(script=viewer_script(), commands=commands)
