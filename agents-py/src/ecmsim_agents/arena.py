"""The observation arena (PROTOCOL.md §3.8): shared memory on the server's host into which the
server writes each reset and step reply's frames, two slots in turn, instead of sending them.

Frames read from an arena are read-only views of it, valid until the server writes the reply
after the next one (EnvPool's rule): copy what must live longer.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import secrets
from pathlib import Path

import numpy as np

#: Where arenas are made (the server accepts no other place).
ARENA_DIR = Path("/dev/shm")

#: Bytes of one depth value per encoding.
DEPTH_BYTES = {"float32": 4, "uint16": 2, "none": 0}


def available() -> bool:
    """Whether this host can make arenas (a writable ``/dev/shm``)."""
    return ARENA_DIR.is_dir() and os.access(ARENA_DIR, os.W_OK)


class Arena:
    """Two slots of ``num_envs`` frames of ``width`` × ``height``: RGB uint8, then depth in the
    ``depth`` encoding, laid out as the protocol says. Made on creation (a file of its own, mode
    0600); :meth:`unlink` removes the file once the server has mapped it, :meth:`close` ends it."""

    def __init__(self, num_envs: int, width: int, height: int, depth: str):
        if depth not in DEPTH_BYTES:
            raise ValueError(f"depth must be one of {sorted(DEPTH_BYTES)}, not {depth!r}")
        self.num_envs, self.width, self.height, self.depth = num_envs, width, height, depth
        pixels = num_envs * width * height
        self._rgb_bytes = 3 * pixels
        self.slot_bytes = pixels * (3 + DEPTH_BYTES[depth])
        self.path = ARENA_DIR / f"ecmsim-arena-{secrets.token_hex(16)}"
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            # Allocated now, not on first write: on a full /dev/shm that write would be a SIGBUS
            # (in the server); here it is an OSError (ENOSPC), and the group gets replies.
            os.posix_fallocate(fd, 0, 2 * self.slot_bytes)
            self._map = mmap.mmap(fd, 2 * self.slot_bytes)
        except BaseException:
            self.unlink()
            raise
        finally:
            os.close(fd)

    def unlink(self) -> None:
        """Removes the file (the mappings stay): nothing is left behind if either side dies."""
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def frames(self, slot: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Read-only views of slot ``slot``'s RGB ``[N, H, W, 3]`` and depth ``[N, H, W]`` (None
        without depth)."""
        if slot not in (0, 1):
            raise ValueError(f"arena slot {slot}: an arena has slots 0 and 1")
        n, h, w = self.num_envs, self.height, self.width
        base = slot * self.slot_bytes
        rgb = np.frombuffer(self._map, np.uint8, self._rgb_bytes, base).reshape(n, h, w, 3)
        rgb.flags.writeable = False
        if self.depth == "none":
            return rgb, None
        dtype = np.dtype("<f4" if self.depth == "float32" else "<u2")
        depth = np.frombuffer(self._map, dtype, n * h * w, base + self._rgb_bytes).reshape(n, h, w)
        depth.flags.writeable = False
        return rgb, depth

    def close(self) -> None:
        """Removes the file and unmaps the arena, unless views of it are still held (then the
        mapping ends with the last of them)."""
        self.unlink()
        with contextlib.suppress(BufferError):
            self._map.close()
