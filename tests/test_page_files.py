"""Images for the page: written once per content, never seen half written (the load bench's
'peer closed connection' came from Gradio rewriting a shared cache file in place)."""

import threading

import numpy as np
from PIL import Image

from app.page_files import page_file


def test_the_same_image_is_one_file_and_reads_back_exactly(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    first = page_file(img, tmp_path)
    mtime = (tmp_path / first.split("/")[-1]).stat().st_mtime_ns
    assert page_file(img.copy(), tmp_path) == first
    assert (tmp_path / first.split("/")[-1]).stat().st_mtime_ns == mtime  # not written again
    assert np.array_equal(np.asarray(Image.open(first)), img)
    other = img.copy()
    other[0, 0, 0] ^= 1
    assert page_file(other, tmp_path) != first
    assert page_file(img[:, :32], tmp_path) != first  # the shape is part of the name


def test_many_visitors_asking_for_one_image_at_once_only_ever_read_whole_files(tmp_path):
    img = np.random.default_rng(1).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    bad: list[str] = []

    def visitor():
        for _ in range(20):
            path = page_file(img, tmp_path)
            try:
                if not np.array_equal(np.asarray(Image.open(path)), img):
                    bad.append("different pixels")
            except Exception as exc:  # truncated or missing
                bad.append(repr(exc))

    threads = [threading.Thread(target=visitor) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad, bad[:3]
    assert [p.suffix for p in tmp_path.iterdir()] == [".png"]  # one file, no parts left
