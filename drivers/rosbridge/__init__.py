"""Target odometry over rosbridge: the only package that owns the rosbridge websocket client.

* `ros_json` — rosbridge JSON ↔ our types (pure; shared with the simulated server);
* `client` — `RosbridgeClient` (background asyncio thread) and `RosbridgeTarget` (the
  `TargetSource` for `ws://` / `wss://` URIs, with the estimator and optional /cmd_vel driving).

Imports groundstation.core only; `client` is one of the two modules that import websockets.
"""


def open_rosbridge_target(uri: str, ctx):
    """Backend factory for `ws://` and `wss://` target sources (see groundstation/apps/backends.py)."""
    from gs_drivers.rosbridge.client import open_rosbridge_target as _open  # websockets only when asked

    return _open(uri, ctx)
