"""The label cache: reused when nothing changed, rebuilt when any file changes."""

from __future__ import annotations

import os
from pathlib import Path

from fruitnet.data.scan import scan_source

from .conftest import write_image


def test_cache_invalidation(tmp_path: Path) -> None:
    img_dir, lab_dir = tmp_path / "images" / "train", tmp_path / "labels" / "train"
    lab_dir.mkdir(parents=True)
    for i in range(3):
        write_image(img_dir / f"{i}.jpg", seed=i)
        (lab_dir / f"{i}.txt").write_text("0 0.5 0.5 0.2 0.2\n")
    recs, rep, hit = scan_source(img_dir, nc=2)
    assert not hit and rep.n_instances == 3
    assert (tmp_path / "labels" / "train.fruitnet-cache.json").is_file()
    recs, rep, hit = scan_source(img_dir, nc=2)
    assert hit and rep.n_instances == 3 and len(recs) == 3
    # a label edited (size and mtime change)
    (lab_dir / "1.txt").write_text("0 0.5 0.5 0.2 0.2\n1 0.3 0.3 0.1 0.1\n")
    recs, rep, hit = scan_source(img_dir, nc=2)
    assert not hit and rep.n_instances == 4
    # same size, new mtime only
    st = os.stat(lab_dir / "0.txt")
    os.utime(lab_dir / "0.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert not scan_source(img_dir, nc=2)[2]
    assert scan_source(img_dir, nc=2)[2]
    # a new image, a removed label, a different nc
    write_image(img_dir / "3.jpg", seed=3)
    recs, rep, hit = scan_source(img_dir, nc=2)
    assert not hit and len(recs) == 4 and rep.counts["label_missing"] == 1
    (lab_dir / "2.txt").unlink()
    recs, rep, hit = scan_source(img_dir, nc=2)
    assert not hit and rep.n_instances == 3 and rep.counts["label_missing"] == 2
    assert not scan_source(img_dir, nc=1)[2]
    # cache=False neither reads nor writes
    assert not scan_source(img_dir, nc=1, cache=False)[2]
    # a corrupt cache file is ignored and rewritten
    cache = tmp_path / "labels" / "train.fruitnet-cache.json"
    cache.write_text("{not json")
    assert not scan_source(img_dir, nc=1)[2] and scan_source(img_dir, nc=1)[2]
