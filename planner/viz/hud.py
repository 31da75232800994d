"""The replay page's HUD: a status line over the meshcat viewer, the ``#t=`` seek, and the loading curtain.

The HUD line shows, per frame, the time, the base angle, the status (in its
colour) and reason, the critical points, the sensed spheres and the true
clearance when given, for a closed loop its clock, the longest control step
since the previous frame and the deadline misses so far, and a legend of the
status colours. ``replay.html#t=2.5``
opens the animation paused at 2.5 s (``&hud=0`` hides the HUD). The page hides
behind a curtain of colour :data:`CURTAIN_RGB` until every drawing command is
handled and the seek is drawn, so a still (:func:`planner.viz.browser.screenshot`)
never shows a half-loaded page.
"""

from __future__ import annotations

import json

import numpy as np

from planner.core.errors import SolverError
from planner.viz.replay_scene import PreparedReplay


def hex_color(rgb) -> int:
    """``0xRRGGBB`` of an RGB triple in [0, 1]."""
    r, g, b = (int(round(255 * float(c))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def hud_data(prep: PreparedReplay) -> dict:
    """The HUD's per-frame data (JSON-ready): title, dt (s), statuses and reasons, base angles (deg), critical
    points, sensed-model sizes, true clearances (mm, None where not finite), frame times (s), colours; for a
    closed loop, the clock, per frame the longest step since the previous frame (ms, None where none ran) and the
    deadline misses so far (None when not given)."""
    n, fr = prep.n, prep.replay.frames
    crit, model_size, clearance = prep.critical_points, prep.model_size, prep.clearance
    return {"title": prep.replay.title, "dt": fr.dt, "status": prep.status, "reasons": prep.reasons,
            "base_deg": np.rad2deg(prep.q[:, 0]).round(2).tolist(),
            "n_critical": [len(c) for c in crit] if crit is not None else [0] * n,
            "model_size": [int(m) for m in model_size] if model_size is not None else None,
            "clearance_mm": ([None if not np.isfinite(c) else round(1e3 * float(c), 1) for c in clearance]
                             if clearance is not None else None),
            "t": [round(float(t), 3) for t in prep.times],
            "clock": fr.clock or None,
            "step_ms": ([None if m is None or not np.isfinite(m) else round(float(m), 2) for m in fr.step_ms]
                        if fr.step_ms is not None else None),
            "deadline_misses": [int(m) for m in fr.deadline_misses] if fr.deadline_misses is not None else None,
            "colors": {k: "#%06x" % hex_color(v) for k, v in prep.palette.items()}}


#: colour of the curtain that hides the page until the replay is loaded (and seeked, with ``#t=``)
CURTAIN_RGB = (1, 2, 3)

_HUD = """
<div id="replay-curtain" style="position:fixed;left:0;top:0;right:0;bottom:0;z-index:10;background:rgb(1,2,3);
 color:#888;font:14px monospace;padding:12px">loading the replay&hellip;</div>
<div id="replay-hud" style="position:absolute;left:8px;top:8px;font:13px/1.35 monospace;background:rgba(255,255,255,.85);
 padding:6px 8px;border-radius:4px;pointer-events:none;max-width:60vw"></div>
<script>
(function () {
  var R = __REPLAY__;
  var hud = document.getElementById("replay-hud");
  document.title = R.title || "replay";
  function legend() {
    return Object.keys(R.colors).map(function (k) {
      return '<span style="color:' + R.colors[k] + '">&#9632; ' + k + '</span>';
    }).join(" ");
  }
  function time() {
    var a = viewer.animator.actions;
    return a.reduce(function (m, x) { return Math.max(m, x.time); }, 0);
  }
  function draw() {
    // the frame whose (discrete) visibility keys are in force: the last one at or before the time
    var n = R.status.length, i = Math.min(n - 1, Math.max(0, Math.floor(time() / R.dt + 1e-3)));
    var st = R.status[i], why = R.reasons[i] ? " (" + R.reasons[i] + ")" : "";
    var c = R.clearance_mm ? R.clearance_mm[i] : null;
    hud.innerHTML = "<b>" + (R.title || "") + "</b><br>t = " + (R.t ? R.t[i] : i * R.dt).toFixed(2) + " s, frame " + i + "/" + (n - 1) +
      ", base " + R.base_deg[i].toFixed(1) + "&deg;<br>status: <span style='color:" + R.colors[st] + "'>" + st + "</span>" + why +
      "<br>critical points: " + R.n_critical[i] + (R.model_size ? ", sensed spheres: " + R.model_size[i] : "") +
      (c !== null && c !== undefined ? "<br>true clearance: " + c.toFixed(1) + " mm" : "") +
      (R.deadline_misses ? "<br>" + (R.clock ? R.clock + " clock: " : "") + "deadline misses " + R.deadline_misses[i] +
        (R.step_ms && R.step_ms[i] !== null ? ", step " + R.step_ms[i].toFixed(2) + " ms" : "") : "") +
      "<br>" + legend();
    requestAnimationFrame(draw);
  }
  var seek = /(?:^|[#&?])t=([0-9.]+)/.exec(location.hash.slice(1) + "&" + location.search.slice(1));
  var wait = setInterval(function () {
    // every drawing command handled (they arrive in any order; a node's placement coming after the seek would
    // stand until the next update of the animation), then seek
    if (!window.viewer || !viewer.animator || viewer.animator.actions.length === 0 ||
        (window.__replayHandled || 0) < R.n_commands) return;
    clearInterval(wait);
    if (/(?:^|[#&?])hud=0/.test(location.hash.slice(1) + "&" + location.search.slice(1))) hud.style.display = "none";
    // 0.1 ms past the time asked for: key times are float32, a frame's own time must not fall just before its key
    if (seek) { viewer.animator.pause(); viewer.animator.seek(parseFloat(seek[1]) + 1e-4); }
    draw();
    // lift the curtain only after two frames have been drawn at the seeked time
    requestAnimationFrame(function () { requestAnimationFrame(function () {
      document.getElementById("replay-curtain").style.display = "none";
    }); });
  }, 10);
})();
</script>
"""


#: where meshcat's static page creates its viewer, before it fetches the inline drawing commands
_VIEWER_LINE = 'var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));'
#: counts the drawing commands the viewer has handled (``window.__replayHandled``), installed before the first
_COUNTER = ("window.__replayHandled = 0; (function (handle) { viewer.handle_command_bytearray = function (b) {"
            " var r = handle.call(viewer, b); window.__replayHandled++; return r; }; })"
            "(viewer.handle_command_bytearray);")


def add_hud(html: str, data: dict) -> str:
    """Insert the HUD and the ``#t=`` seek handler before ``</body>``, and the command counter it waits for."""
    data = {**data, "n_commands": html.count('fetch("data:application/octet-binary;base64,')}
    snippet = _HUD.replace("__REPLAY__", json.dumps(data).replace("</", "<\\/"))
    i = html.rfind("</body>")
    j = html.find(_VIEWER_LINE)
    if i < 0 or j < 0 or html.count(_VIEWER_LINE) != 1:
        raise SolverError("meshcat's static HTML has no </body> or not one viewer: unexpected meshcat version")
    j += len(_VIEWER_LINE)
    return html[:j] + " " + _COUNTER + html[j:i] + snippet + html[i:]
