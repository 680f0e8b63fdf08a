"""Ends and start poses from the whole shape (issue 11): the bone phantoms, the end
choice, the user's start direction / start points, and the pipeline's use of them."""

import json

import numpy as np
import pytest

from igl_tubecorr.correspondence.ends import (
    _swap_parametrization,
    choose_ends,
    shape_tips,
)
from igl_tubecorr.correspondence.options import EndOptions
from igl_tubecorr.correspondence.user_ends import (
    parse_start_direction,
    read_start_points,
    start_points_for,
)
from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms.bones import BonePopulation, make_bones

#: the default bone phantoms, built so that the rigid stage alone gets some wrong
#: (bulbs 20 % apart, a condyle lobe at the foot, a random shaft taper; see
#: igl_tubecorr.phantoms.bones): 10 of 40 shapes flipped, 5 populations of 8
HARD = {}


def _start_at_head(choices, pop):
    return np.array([np.linalg.norm(c.start_tip - h) < np.linalg.norm(c.tips[1 - c.start] - h)
                     for c, h in zip(choices, pop.heads, strict=True)])


# ------------------------------------------------------------------ phantoms
def test_bones_are_closed_outward_with_known_head(tmp_path):
    from igl_tubecorr.mesh import boundary_loops

    pop = make_bones(3, seed=4, n_vertices=900, twins=1)
    assert len(pop) == 4 and pop.twin_of.tolist() == [-1, -1, -1, 0]
    assert pop.upside_down.tolist() == [False, True, False, False]
    for (V, F), h, f, hv in zip(pop.meshes, pop.heads, pop.feet, pop.head_vertex,
                                strict=True):
        assert len(boundary_loops(V, F)) == 0
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0  # outward: positive volume
        assert len(V) - len({tuple(sorted(e)) for e in
                             np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
                             .tolist()}) + len(F) == 2  # closed genus 0
        assert np.allclose(V[hv], h)
        # the head bulb is the bigger one (the foot's lobe is on one side only)
        ax = (h - f) / np.linalg.norm(h - f)
        s = (V - f) @ ax / np.linalg.norm(h - f)
        rad = np.linalg.norm((V - f) - np.outer((V - f) @ ax, ax), axis=1)
        assert np.median(rad[(s > 0.85) & (s < 0.95)]) > np.median(rad[(s > 0.05) & (s < 0.15)])
    # the twin is the same surface (every vertex exactly on the analytic bone of
    # the original's parameters), with another triangulation
    assert len(pop.meshes[3][0]) != len(pop.meshes[0][0])
    assert pop.shapes[3].params() == pop.shapes[0].params()
    for k in (0, 3):
        L = (pop.meshes[k][0] - pop.translations[k]) @ pop.rotations[k]
        rho = np.hypot(L[:, 0], L[:, 1])
        th = np.arctan2(L[:, 1], L[:, 0])
        assert np.abs(rho - pop.shapes[0].radius(L[:, 2], th)).max() < 1e-6 * pop.shapes[0].length
    pop.save(tmp_path / "b")
    back = BonePopulation.load(tmp_path / "b")
    assert back.names == pop.names and np.allclose(back.heads, pop.heads)
    assert back.upside_down.tolist() == pop.upside_down.tolist()


def test_cli_phantoms_bones(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    out = tmp_path / "bones"
    assert main(["phantoms", "bones", "--out", str(out), "--n", "3", "--vertices", "600",
                 "--twins", "1", "--poses", "scanner", "--no-progress"]) == 0
    idx = json.loads((out / "bones.json").read_text())
    assert [s["twin_of"] for s in idx["shapes"]] == [-1, -1, -1, 0]
    assert all((out / s["file"]).is_file() for s in idx["shapes"])
    assert "wrote 4 bones" in capsys.readouterr().out


# ------------------------------------------------------------ user options
def test_parse_start_direction():
    assert np.allclose(parse_start_direction("0,0,2"), [0, 0, 1])
    assert np.allclose(parse_start_direction([3, 4, 0]), [0.6, 0.8, 0])
    for bad in ("0,0", "a,b,c", "0,0,0", "1,2,3,4", "nan,0,1"):
        with pytest.raises(OptionError, match="start direction"):
            parse_start_direction(bad)


def test_read_start_points(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("name,x,y,z\nb0, 1, 2, 3\n\n# a comment\nb1,4,5,6\n")
    pts = read_start_points(p)
    assert sorted(pts) == ["b0", "b1"] and np.allclose(pts["b1"], [4, 5, 6])
    p.write_text("b0,1,2\n")
    with pytest.raises(OptionError, match="line 1: expected 4 fields"):
        read_start_points(p)
    p.write_text("b0,1,2,x\n")
    with pytest.raises(OptionError, match="line 1: x,y,z must be finite numbers"):
        read_start_points(p)
    p.write_text("b0,1,2,3\nb0,1,2,3\n")
    with pytest.raises(OptionError, match="given twice"):
        read_start_points(p)
    with pytest.raises(OptionError, match="not found"):
        read_start_points(tmp_path / "none.csv")
    with pytest.raises(OptionError, match=r"unknown shape name\(s\) \['zz'\]"):
        start_points_for(["b0"], {"b0": (0, 0, 0), "zz": (1, 1, 1)})
    with pytest.raises(OptionError, match=r"no point for \['b1'\]"):
        start_points_for(["b0", "b1"], {"b0": (0, 0, 0)})
    with pytest.raises(OptionError, match="not both"):
        EndOptions(start_direction=(0, 0, 1), start_points={"a": (0, 0, 0)})
    with pytest.raises(OptionError, match="whole-shape"):
        EndOptions(mode="rigid", start_direction=(0, 0, 1))


# ------------------------------------------------------------- the choice
@pytest.fixture(scope="module")
def hard_bones():
    return make_bones(6, seed=1, n_vertices=1200, **HARD)


def test_whole_shape_ends_consistent(hard_bones):
    """Every shape's start is the same anatomical end (all heads or all feet), poses
    bring the heads together."""
    pop = hard_bones
    ch = choose_ends(pop.meshes, names=pop.names)
    at = _start_at_head(ch, pop)
    assert at.all() or not at.any(), at
    assert not any(c.ambiguous for c in ch)
    assert all(c.residuals[1] - c.residuals[0] > c.margin for c in ch)
    # the poses map every start tip near the same point of the common frame
    starts = np.array([c.R @ c.start_tip + c.t for c in ch])
    lengths = [np.linalg.norm(c.tips[0] - c.tips[1]) for c in ch]
    assert np.linalg.norm(starts - starts.mean(axis=0), axis=1).max() < 0.25 * min(lengths)
    for c in ch:
        assert np.allclose(c.R @ c.R.T, np.eye(3), atol=1e-9) and np.linalg.det(c.R) > 0


def test_start_direction_and_points(hard_bones):
    pop = make_bones(4, seed=2, n_vertices=900, poses="scanner", upside_down=0, **HARD)
    ch = choose_ends(pop.meshes, names=pop.names, start_direction="0,0,1")
    assert _start_at_head(ch, pop).all()
    assert {c.method for c in ch} == {"start-direction"}
    ch = choose_ends(pop.meshes, names=pop.names, start_direction=(0, 0, -1))
    assert not _start_at_head(ch, pop).any()
    # start points near the true heads, on a population with shapes upside down
    pop = hard_bones
    rng = np.random.default_rng(0)
    pts = {n: h + rng.normal(size=3) for n, h in zip(pop.names, pop.heads, strict=True)}
    ch = choose_ends(pop.meshes, names=pop.names, start_points=pts)
    assert _start_at_head(ch, pop).all()
    assert {c.method for c in ch} == {"start-points"}
    # a direction across the shapes cannot choose: a clear error
    with pytest.raises(OptionError, match="nearly\\) level along it"):
        ax = pop.heads[0] - pop.feet[0]
        perp = np.cross(ax, [1.0, 0, 0])
        choose_ends(pop.meshes[:1] * 2, names=["a", "b"], start_direction=perp)


def test_symmetric_shapes_are_ambiguous():
    """Exactly end-symmetric bones (no bulb difference, no lobe, no taper): the two end
    choices fit equally well, within the margin; the shapes are flagged."""
    pop = make_bones(3, seed=3, n_vertices=900, bulb_difference=0.0, condyle=0.0, taper_sd=0.0)
    ch = choose_ends(pop.meshes, names=pop.names)
    assert all(c.ambiguous for c in ch)
    assert all(abs(c.residuals[1] - c.residuals[0]) <= c.margin for c in ch)


def test_open_tube_tips_and_swap():
    """Open tubes: the tips are the loop centroids; the parametrization swap keeps the
    faces' orientation and moves u1 = 0 to the other loop."""
    from support.pipeline import bumpy_tube

    from igl_tubecorr.parametrization import parametrize
    from igl_tubecorr.parametrization._common import flipped_faces

    V, F = bumpy_tube()
    tips = shape_tips(V, F)
    assert np.allclose(sorted(tips[:, 2]), [0.0, 6.0])
    par = parametrize(V, F)
    w = _swap_parametrization(V, F, par.u, par.height)
    assert not flipped_faces(F, w).any()
    new_start = set(np.flatnonzero(w[:, 1] < 1e-9).tolist())
    old_end = set(np.flatnonzero(par.u[:, 1] > par.height - 1e-9).tolist())
    assert new_start == old_end and len(new_start) > 3
    assert np.allclose(w[:, 1], par.height - par.u[:, 1])
    assert w[:, 0].min() >= 0 and w[:, 0].max() < 2 * np.pi


# ----------------------------------------------------------- the pipeline
FAST = dict(n_landmarks=300, n_samples=1500, n_init=200, rigid_maxiter=15, template=(16, None))


def _flipped(res, pop):
    """Shapes whose corresponded vertex ``k`` (the one nearest shape 0's head) is nearer
    their foot than their head."""
    k = int(np.argmin(np.linalg.norm(res.corresponded(0) - pop.heads[0], axis=1)))
    return [i for i in range(len(pop)) if
            np.linalg.norm(res.corresponded(i)[k] - pop.heads[i]) >
            np.linalg.norm(res.corresponded(i)[k] - pop.feet[i])]


def test_pipeline_no_flips_and_old_code_flips(hard_bones, tmp_path):
    """Vertex k of the corresponded mesh lies at the head of every shape; with the
    rigid stage alone (the code before issue 11) the same test fails (2 of these 6
    shapes flipped when measured)."""
    from igl_tubecorr.correspondence.pipeline import correspond

    pop = hard_bones
    res = correspond(pop.meshes, names=pop.names, puncture=True, levels=0, out=tmp_path / "r",
                     **FAST)
    assert _flipped(res, pop) == []
    info = json.loads((tmp_path / "r" / "correspondence.json").read_text())
    ends = info["ends"]
    assert [e["name"] for e in ends] == pop.names
    assert {e["method"] for e in ends} == {"whole-shape"}
    assert not any(e["ambiguous"] for e in ends)
    assert info["options"]["ends"]["mode"] == "whole-shape"
    # every closed shape was cut again at the corresponding points; whether its
    # parametrization then had to be turned end for end (caps with it) depends on
    # which cut loop the parametrization starts at: either way vertex k (on the head's
    # cap when the template has caps) stays at every head
    assert all(e["cut_in_correspondence"] for e in ends)
    assert all(isinstance(e["swapped_parametrization"], bool) for e in ends)
    k = int(np.argmin(np.linalg.norm(res.corresponded(0) - pop.heads[0], axis=1)))
    for i, s in enumerate(pop.shapes):
        assert np.linalg.norm(res.corresponded(i)[k] - pop.heads[i]) < 0.05 * s.length
    # every chosen start tip is the same end: all heads or all feet
    at = [np.linalg.norm(np.array(e["start_tip"]) - h) < np.linalg.norm(np.array(e["end_tip"]) - h)
          for e, h in zip(ends, pop.heads, strict=True)]
    assert all(at) or not any(at)
    old = correspond(pop.meshes, names=pop.names, puncture=True, levels=0, ends="rigid", **FAST)
    assert len(_flipped(old, pop)) > 0
    assert "ends" not in old.info


def test_pipeline_start_direction_scanner_frames():
    from igl_tubecorr.correspondence.pipeline import correspond

    pop = make_bones(4, seed=5, n_vertices=900, poses="scanner", upside_down=0, **HARD)
    res = correspond(pop.meshes, names=pop.names, puncture=True, levels=0,
                     start_direction=(0, 0, 1), **FAST)
    assert _flipped(res, pop) == []
    assert {e["method"] for e in res.info["ends"]} == {"start-direction"}
    # vertex k of the start ring is at the head: the start end (u1 = 0) is the head
    start = res.sample(0, np.array([[0.0, 0.0]]))[0]
    assert np.linalg.norm(start - pop.heads[0]) < np.linalg.norm(start - pop.feet[0])


def test_cli_start_points_errors(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    pop = make_bones(3, seed=0, n_vertices=600)
    pop.save(tmp_path / "b")
    files = [str(tmp_path / "b" / f"{n}.ply") for n in pop.names]
    csv = tmp_path / "s.csv"
    csv.write_text("bones_000,0,0,0\nbones_002,0,0,0\nbones_009,1,1,1\n")
    out = tmp_path / "run"
    assert main(["correspond", *files, "--out", str(out), "--puncture",
                 "--start-points", str(csv)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown shape name(s) ['bones_009']" in err[0], err
    assert "no point for ['bones_001']" in err[0]
    assert not out.exists()
    assert main(["correspond", *files, "--out", str(out), "--start-direction", "1,2"]) == 1
    err = capsys.readouterr().err.strip()
    assert "--start-direction" in err and "three numbers" in err
    assert main(["correspond", *files, "--out", str(out), "--ends", "rigid",
                 "--start-direction", "0,0,1"]) == 1
    assert "needs --ends whole-shape" in capsys.readouterr().err
    assert not out.exists()


def test_a_mostly_end_symmetric_population_leaves_every_end_to_the_rigid_stage(caplog):
    """Plain tubes (the cylinders phantoms) are end-symmetric: when most shapes are
    ambiguous, the few decided ones must not anchor the rest (measured: a remeshed twin
    came out 52 mm from its original, median, when 1 decided shape of 7 anchored the
    others; 0.010 mm with every end left to the rigid stage)."""
    import logging

    import pymeshlab

    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.phantoms import make_population

    pop = make_population("cylinders", 6, seed=0)
    V, F = pop.meshes[0]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.apply_filter("meshing_isotropic_explicit_remeshing", iterations=5,
                    targetlen=pymeshlab.PercentageValue(1.5))
    twin = (np.array(ms.current_mesh().vertex_matrix()),
            np.array(ms.current_mesh().face_matrix()))
    with caplog.at_level(logging.WARNING):
        res = correspond([*pop.meshes, twin], levels=0, n_landmarks=1000)
    recs = res.info["ends"]
    assert 2 * sum(bool(r["ambiguous"]) for r in recs) > len(recs)
    assert not any(r["fixed"] for r in recs)
    assert "the rigid stage chooses every shape's end" in caplog.text
    d = np.linalg.norm(res.corresponded(0) - res.corresponded(6), axis=1)
    assert np.median(d) < 0.05 * np.ptp(V, axis=0).max(), np.median(d)


def test_closed_shapes_scored_on_their_end_regions():
    """A tapered bone (bones_009 of this population: taper -0.11, the others within
    +-0.09) fits the population's mean as well with its ends swapped over the whole
    surface, the shaft's taper deciding; over its end regions its head and condyles
    decide. Every start end is then the same anatomical end, none ambiguous."""
    pop = make_bones(10, seed=0, n_vertices=1000)
    ch = choose_ends(pop.meshes, names=pop.names)
    at = _start_at_head(ch, pop)
    assert at.all() or not at.any(), at
    assert not any(c.ambiguous for c in ch)
    whole = choose_ends(pop.meshes, names=pop.names, end_fraction=None)
    gap = [c.residuals[1] - c.residuals[0] for c in ch]
    gap_whole = [c.residuals[1] - c.residuals[0] for c in whole]
    # the end regions tell the worst shape's ends apart by more than the whole surface
    assert min(gap) > min(gap_whole)
    with pytest.raises(OptionError, match="end_fraction"):
        choose_ends(pop.meshes[:2], end_fraction="ends")


def test_an_end_symmetric_population_of_open_tubes_is_probed():
    """32 beams (end-symmetric): 8 of them are aligned, most are ambiguous, so the
    others are not measured and the pipeline leaves every end to the rigid stage; the
    disks (a flange off the middle) are decided on the probe, so the whole
    population is aligned."""
    from igl_tubecorr.correspondence import ends
    from igl_tubecorr.phantoms import make_population

    pop = make_population("beams", ends.PROBE_FROM, seed=0, n_vertices=800)
    ch = choose_ends(pop.meshes, names=pop.names)
    assert [c.name for c in ch] == list(pop.names)
    assert all(c.ambiguous for c in ch)
    measured = [bool(np.isfinite(c.residuals).all()) for c in ch]
    assert sum(measured) == ends.PROBE_SHAPES
    assert all(c.margin > 0 for c in ch)
    tips = [shape_tips(V, F) for V, F in pop.meshes]
    assert all(np.allclose(c.tips, t) for c, t in zip(ch, tips, strict=True))
    disks = make_population("disks", ends.PROBE_FROM, seed=0, n_vertices=800)
    assert ends._probe(disks.meshes, list(disks.names), [shape_tips(V, F) for V, F in
                                                         disks.meshes],
                       n_samples=1000, rounds=2, margin=ends.AMBIGUITY_MARGIN, seed=0,
                       end_fraction=None, max_anchors=6) is None
