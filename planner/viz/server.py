"""Finding a replay file, and serving its folder over HTTP to a browser (``planner view``)."""

from __future__ import annotations

import functools
import http.server
import logging
import webbrowser
from pathlib import Path

from planner.core.errors import MissingFile

log = logging.getLogger(__name__)


def find_replay(path: Path | str, name: str | None = None) -> Path:
    """The replay file ``path`` names: the file itself, or ``name`` (default ``replay.html``) in that folder.

    Raises:
        FileNotFoundError: no such file (the message lists the replays the folder has).
    """
    p = Path(path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise MissingFile(f"no result folder or replay file {p}")
    f = p / (name or "replay.html")
    if not f.is_file():
        have = sorted(x.name for x in p.glob("replay*.html"))
        raise MissingFile(f"no {f.name} in {p}" + (f" (it has {', '.join(have)})" if have else
                                                         " (run the experiment with meshcat installed)"))
    return f


def serve(html: Path | str, *, host: str = "127.0.0.1", port: int = 0, open_browser: bool = True) -> int:
    """Serve the folder of ``html`` over HTTP on ``host:port`` (0: a free port) until interrupted.

    Prints the URL of the replay (one line, flushed) before serving; opens it in the default browser
    when ``open_browser``. Returns 0 after Ctrl-C.
    """
    html = Path(html).resolve()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format, *args):  # noqa: A002 - the base class's name
            log.debug("view: " + format, *args)

    handler = functools.partial(Quiet, directory=str(html.parent))
    with http.server.ThreadingHTTPServer((host, int(port)), handler) as httpd:
        url = f"http://{host}:{httpd.server_address[1]}/{html.name}"
        print(url, flush=True)
        if open_browser:
            webbrowser.open(url, new=2)
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
    return 0
