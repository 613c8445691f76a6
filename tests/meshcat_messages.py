"""Read back what Meshcat holds, through its own messages (msgpack, as the browser gets them):
the last transform and property set at a path, and the commands of a `StaticHtml()` page."""

import base64
import re

import msgpack
import numpy as np

_DATA = re.compile(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"')


def transform(meshcat, path) -> np.ndarray:
    """The 4x4 matrix last set at `path` (Meshcat stores it column-major)."""
    message = msgpack.unpackb(meshcat._GetPackedTransform(path))
    return np.array(message["matrix"], dtype=float).reshape(4, 4).T


def visible(meshcat, path) -> bool:
    return bool(msgpack.unpackb(meshcat._GetPackedProperty(path, "visible"))["value"])


def html_commands(html: str) -> list[dict]:
    """Every command a StaticHtml page replays into its viewer, in order."""
    return [msgpack.unpackb(base64.b64decode(blob)) for blob in _DATA.findall(html)]


def html_animation(html: str) -> dict:
    """The published animation of a StaticHtml page: path -> {track name: (times, values)}."""
    out = {}
    for command in html_commands(html):
        if command.get("type") != "set_animation":
            continue
        for animation in command["animations"]:
            tracks = out.setdefault(animation["path"], {})
            fps = animation["clip"]["fps"]
            for track in animation["clip"]["tracks"]:
                keys = track["keys"]
                tracks[track["name"]] = (np.array([k["time"] for k in keys], dtype=float) / fps,
                                         [k["value"] for k in keys])
    return out
