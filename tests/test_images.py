"""Table-driven: unusual and malformed inputs either load correctly or fail clearly,
and no failure leaves a session folder behind."""

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from glados.settings.config import preset
from glados.io.images import ImageInputError, load_image
from glados.sessions.store import SessionStore

from helpers.images import textured, write


def _png_header_only(path, w, h):
    # a valid PNG signature + IHDR declaring w x h, and no image data
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + struct.pack(">I", 0) + b"IEND" + struct.pack(">I", zlib.crc32(b"IEND")))


def _exif_rotated(path):
    im = Image.fromarray(textured(80, 40, seed=3))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise on display
    im.save(path, "JPEG", exif=exif.tobytes())


def _make(kind, path):
    rgb = textured(96, 64, seed=1)
    if kind == "jpeg":
        write(path, rgb, format="JPEG", quality=90)
    elif kind == "png":
        write(path, rgb, format="PNG")
    elif kind == "webp":
        write(path, rgb, format="WEBP")
    elif kind == "grey":
        Image.fromarray(rgb).convert("L").save(path, "PNG")
    elif kind == "cmyk":
        Image.fromarray(rgb).convert("CMYK").save(path, "JPEG")
    elif kind == "png16":
        Image.fromarray((rgb[..., 0].astype(np.uint16) * 257)).save(path, "PNG")
    elif kind == "rgba":
        a = np.dstack([rgb, np.full(rgb.shape[:2], 128, np.uint8)])
        Image.fromarray(a, "RGBA").save(path, "PNG")
    elif kind == "palette":
        Image.fromarray(rgb).convert("P").save(path, "PNG")
    elif kind == "exif_rotated":
        _exif_rotated(path)
    elif kind == "gif_animated":
        frames = [Image.fromarray(textured(64, 64, seed=s)).convert("P") for s in range(3)]
        frames[0].save(path, "GIF", save_all=True, append_images=frames[1:])
    elif kind == "truncated_jpeg":
        buf = io.BytesIO()
        Image.fromarray(textured(256, 192)).save(buf, "JPEG", quality=95)
        path.write_bytes(buf.getvalue()[: len(buf.getvalue()) // 3])
    elif kind == "one_pixel":
        write(path, np.zeros((1, 1, 3), np.uint8), format="PNG")
    elif kind == "huge_header":
        _png_header_only(path, 30000, 30000)
    elif kind == "text_as_jpg":
        path.write_text("this is not a photo, just text in a file named .jpg\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "random_bytes":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif kind == "extreme_aspect":
        write(path, textured(2000, 40), format="PNG")
    elif kind == "directory":
        path.mkdir()
    elif kind == "missing":
        pass
    elif kind == "tiff_float":
        Image.fromarray(rgb[..., 1].astype(np.float32) / 255.0, mode="F").save(path, "TIFF")
    else:
        raise AssertionError(kind)


# kind, file name, expected: a (width, height) that loads, or a fragment of the error
CASES = [
    ("jpeg", "a.jpg", (96, 64)),
    ("png", "a.png", (96, 64)),
    ("webp", "a.webp", (96, 64)),
    ("grey", "g.png", (96, 64)),
    ("cmyk", "c.jpg", (96, 64)),
    ("png16", "p16.png", (96, 64)),
    ("rgba", "t.png", (96, 64)),
    ("palette", "pal.png", (96, 64)),
    ("exif_rotated", "r.jpg", (40, 80)),
    ("gif_animated", "anim.gif", (64, 64)),
    ("tiff_float", "f.tif", (96, 64)),
    ("truncated_jpeg", "cut.jpg", "truncated"),
    ("one_pixel", "dot.png", "at least"),
    ("huge_header", "bomb.png", "MP"),
    ("text_as_jpg", "notes.jpg", "text"),
    ("empty", "empty.jpg", "empty"),
    ("random_bytes", "noise.jpg", "not an image"),
    ("extreme_aspect", "strip.png", "aspect ratio"),
    ("directory", "folder.jpg", "folder"),
    ("missing", "nothere.jpg", "not found"),
]


@pytest.mark.parametrize("kind,name,expected", CASES, ids=[c[0] for c in CASES])
def test_input_table(tmp_path, kind, name, expected):
    path = tmp_path / name
    _make(kind, path)
    before = path.read_bytes() if path.is_file() else None
    if isinstance(expected, tuple):
        img = load_image(path)
        assert img.rgb.dtype == np.uint8 and img.rgb.ndim == 3 and img.rgb.shape[2] == 3
        assert img.size == expected
        assert img.rgb.std() > 1  # real content came through
    else:
        with pytest.raises(ImageInputError) as err:
            load_image(path)
        assert name in str(err.value) and expected in str(err.value)
    if before is not None:
        assert path.read_bytes() == before  # never modified


def test_conversions_are_correct(tmp_path):
    rgb = textured(96, 64, seed=1)
    a = np.dstack([rgb, np.zeros(rgb.shape[:2], np.uint8)])
    a[:, :48, 3] = 255
    Image.fromarray(a, "RGBA").save(tmp_path / "half.png")
    img = load_image(tmp_path / "half.png")
    assert np.array_equal(img.rgb[:, :48], rgb[:, :48])
    assert np.all(img.rgb[:, 48:] == 255)  # transparent -> white
    Image.fromarray((rgb[..., 0].astype(np.uint16) * 257)).save(tmp_path / "p16.png")
    assert np.array_equal(load_image(tmp_path / "p16.png").rgb[..., 1], rgb[..., 0])
    _exif_rotated(tmp_path / "r.jpg")
    upright = load_image(tmp_path / "r.jpg").rgb
    raw = np.asarray(Image.open(tmp_path / "r.jpg").convert("RGB"))
    assert np.abs(upright.astype(int) - np.rot90(raw, -1).astype(int)).mean() < 2


@pytest.mark.parametrize("kind", ["truncated_jpeg", "huge_header", "text_as_jpg", "empty", "one_pixel"])
def test_bad_input_leaves_no_session_behind(tmp_path, kind):
    good = write(tmp_path / "good.png", textured(96, 64), format="PNG")
    bad = tmp_path / f"bad_{kind}.jpg"
    _make(kind, bad)
    root = tmp_path / "sessions"
    store = SessionStore(root)
    with pytest.raises(ImageInputError):
        store.create([good, bad], preset("cpu"))
    assert not root.exists() or list(root.iterdir()) == []
