import os
import stat

import pytest

from igl_tubecorr._io import atomic_path, write_json, write_text


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_respects_umask(tmp_path):
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.txt", "x")
        write_json(tmp_path / "b.json", {"a": 1})
    finally:
        os.umask(old)
    for name in ("a.txt", "b.json"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o644, oct(mode)


def test_path_set_is_same_path_with_any(tmp_path):
    """PathSet membership is same_path with one of its paths: the path, a link, an inode."""
    import os

    from igl_tubecorr._io.folder import PathSet, same_path

    a = tmp_path / "a.ply"
    a.write_text("x")
    (tmp_path / "sub").mkdir()
    link = tmp_path / "sub" / "link.ply"
    link.symlink_to(a)
    hard = tmp_path / "hard.ply"
    os.link(a, hard)
    other = tmp_path / "b.ply"
    other.write_text("y")
    s = PathSet([a, tmp_path / "missing.ply"])
    for q in (a, tmp_path / "sub" / ".." / "a.ply", link, hard, other,
              tmp_path / "missing.ply", tmp_path / "none.ply"):
        assert (q in s) == any(same_path(p, q) for p in (a, tmp_path / "missing.ply")), q
    assert a in s and link in s and hard in s and other not in s
