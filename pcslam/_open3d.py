"""The one place Open3D is imported.

Open3D's Linux wheel links against ``libusb-1.0.so.0``, which a fresh machine usually
lacks; ``import open3d`` then fails. The ``libusb-package`` wheel ships that library, and
loading it with ``RTLD_GLOBAL`` before Open3D makes the dynamic linker find it — no root,
no manual step. Every module that needs Open3D calls :func:`open3d` instead of importing it.
"""

from __future__ import annotations

import ctypes
import functools
from types import ModuleType

from pcslam import PcslamError


@functools.cache
def open3d() -> ModuleType:
    """Return the ``open3d`` module, preloading the bundled libusb first."""
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is not None:
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except (ImportError, OSError):
        # Fall through: a system libusb may exist, and the import below says if not.
        pass
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise PcslamError(
            f"cannot import open3d ({exc}). Reinstall pcslam's dependencies with "
            "`make test` (or `pip install open3d libusb-package`)."
        ) from exc
    return o3d
