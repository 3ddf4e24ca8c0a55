"""The operator's dashboard, served by the daemon over HTTP (``harvestd run --http``).

``server``: its place in the daemon's lifecycle; ``app``: the aiohttp application (the page,
the JSON reads, the commands through ``Service.handle``, ``/metrics``); ``live``: the
server-sent events; ``frame``: the last camera frame as a JPEG with its detections and the
target; ``access``: the command token and the Host check; ``static/``: the page itself (one
HTML, one JS, one CSS file; no build step).
"""

from harvestd.web.access import TOKEN_NAME, token_path
from harvestd.web.server import DashboardServer, listen

__all__ = ["TOKEN_NAME", "DashboardServer", "listen", "token_path"]
