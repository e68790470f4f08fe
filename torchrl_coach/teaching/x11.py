"""A private X server and reading a window's pixels from it (end-to-end tests, benchmarks).

:func:`start_xvfb` starts Debian's ``Xvfb`` on a free display number;
:func:`grab_window` reads what the X server holds for a window with
``XGetImage`` (libX11 through ctypes), i.e. what a person would see, not what
the program believes it drew. Nothing here needs a Python X library.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass

import numpy as np

#: ``XGetImage``'s ``ZPixmap`` format and ``AllPlanes`` mask.
Z_PIXMAP = 2
ALL_PLANES = 0xFFFFFFFFFFFFFFFF


class _XImage(ctypes.Structure):
    # Xlib.h's XImage, up to the function table (destroy_image frees it).
    _fields_ = [
        ("width", ctypes.c_int),
        ("height", ctypes.c_int),
        ("xoffset", ctypes.c_int),
        ("format", ctypes.c_int),
        ("data", ctypes.POINTER(ctypes.c_ubyte)),
        ("byte_order", ctypes.c_int),
        ("bitmap_unit", ctypes.c_int),
        ("bitmap_bit_order", ctypes.c_int),
        ("bitmap_pad", ctypes.c_int),
        ("depth", ctypes.c_int),
        ("bytes_per_line", ctypes.c_int),
        ("bits_per_pixel", ctypes.c_int),
        ("red_mask", ctypes.c_ulong),
        ("green_mask", ctypes.c_ulong),
        ("blue_mask", ctypes.c_ulong),
        ("obdata", ctypes.c_void_p),
        ("create_image", ctypes.c_void_p),
        ("destroy_image", ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)),
    ]


def _xlib() -> ctypes.CDLL:
    lib = ctypes.CDLL("libX11.so.6")
    lib.XOpenDisplay.restype = ctypes.c_void_p
    lib.XOpenDisplay.argtypes = [ctypes.c_char_p]
    lib.XCloseDisplay.argtypes = [ctypes.c_void_p]
    lib.XGetGeometry.argtypes = [ctypes.c_void_p, ctypes.c_ulong] + [ctypes.c_void_p] * 7
    lib.XGetImage.restype = ctypes.POINTER(_XImage)
    lib.XGetImage.argtypes = [
        ctypes.c_void_p,
        ctypes.c_ulong,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_uint,
        ctypes.c_uint,
        ctypes.c_ulong,
        ctypes.c_int,
    ]
    return lib


def grab_window(display: str, window: int) -> np.ndarray:
    """The window's pixels as the X server holds them: an (H, W, 3) uint8 RGB array."""
    lib = _xlib()
    dpy = lib.XOpenDisplay(display.encode())
    if not dpy:
        raise RuntimeError(f"cannot open X display {display!r}.")
    try:
        root, x, y = ctypes.c_ulong(), ctypes.c_int(), ctypes.c_int()
        w, h, border, depth = (ctypes.c_uint() for _ in range(4))
        args = (root, x, y, w, h, border, depth)
        if not lib.XGetGeometry(dpy, window, *(ctypes.byref(a) for a in args)):
            raise RuntimeError(f"no window {window:#x} on {display}.")
        image_p = lib.XGetImage(dpy, window, 0, 0, w.value, h.value, ALL_PLANES, Z_PIXMAP)
        if not image_p:
            raise RuntimeError(f"XGetImage failed for window {window:#x}.")
        image = image_p.contents
        try:
            if image.bits_per_pixel != 32 or image.depth < 24:
                raise RuntimeError(f"unsupported X visual: {image.bits_per_pixel} bpp.")
            raw = np.ctypeslib.as_array(image.data, shape=(image.height * image.bytes_per_line,))
            rows = raw.reshape(image.height, image.bytes_per_line)[:, : 4 * image.width]
            bgrx = rows.reshape(image.height, image.width, 4)
            return bgrx[..., [2, 1, 0]].copy()  # little-endian 0x00RRGGBB: B, G, R, X bytes
        finally:
            image.destroy_image(ctypes.cast(image_p, ctypes.c_void_p))
    finally:
        lib.XCloseDisplay(dpy)


@dataclass
class Xvfb:
    """A running ``Xvfb``: its display name (``":7"``) and process."""

    display: str
    process: subprocess.Popen

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def start_xvfb(size: tuple[int, int] = (1280, 800), timeout: float = 10.0) -> Xvfb:
    """Starts ``Xvfb`` on a free display (it writes the number it took to a pipe).

    Raises ``RuntimeError`` when ``Xvfb`` is missing or does not come up.
    """
    binary = shutil.which("Xvfb")
    if binary is None:
        raise RuntimeError("Xvfb is not installed (Debian: apt-get install xvfb).")
    read_fd, write_fd = os.pipe()
    log = tempfile.TemporaryFile()  # a pipe left unread could fill up and stall the server
    process = subprocess.Popen(
        [binary, "-displayfd", str(write_fd), "-screen", "0", f"{size[0]}x{size[1]}x24"]
        + ["-nolisten", "tcp"],
        pass_fds=(write_fd,),
        stdout=subprocess.DEVNULL,
        stderr=log,
    )
    os.close(write_fd)
    deadline = time.monotonic() + timeout
    number = b""
    os.set_blocking(read_fd, False)
    try:
        while not number.endswith(b"\n"):
            if process.poll() is not None:
                log.seek(0)
                err = log.read().decode(errors="replace")
                raise RuntimeError(f"Xvfb exited with {process.returncode}: {err[-500:]}")
            if time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(f"Xvfb did not start within {timeout} s.")
            try:
                number += os.read(read_fd, 16)
            except BlockingIOError:
                time.sleep(0.02)
    finally:
        os.close(read_fd)
    return Xvfb(display=f":{int(number)}", process=process)
