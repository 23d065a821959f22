"""FetchSlide with ``puck_hand="cylinder"``: the hand-puck contact is the original's finger-box / cylinder contact
(docs/ENV_FETCH.md, "Slide transfer").

MJX has no box-cylinder collision. This option lets the fingers touch the puck through margin-free copies of
their boxes (`fm.PUCK_HAND_COPY`, as the default sphere does) and a capsule of the cylinder's radius and
half-height, whose caps `physics.CapsuleAsCylinder` flattens. These tests put the puck at chosen places around the closed hand of the
setup state (beside a finger face, at a finger's vertical edge, under a finger's bottom face, under it near
the rim, just out of reach) and compare, per finger, the signed distance of our env's contacts (after every
contact fix of the env's own substep) with C MuJoCo's distance between the original finger box and the
original cylinder (`mj_geomDistance`, float64).

Why it holds across processors: these are distances between two fixed shapes, computed once, with no
dynamics in between (nothing chaotic to amplify a rounding difference). Our side runs in float32 on
positions of O(1 m) (rounding ~1e-7 m per operation, a few dozen operations); C's convex distance converges
to ~1e-6 m (`ccd_tolerance`). `DIST_TOL` (2e-5 m) is 20x C's tolerance and > 100x float32 rounding, and 25x
smaller than what the test exists to catch (one geometric exception, the tilted finger over the rim, has its
own bound computed from the tilt: `_rim_tolerance`): the hand sphere this replaced, and the margin-grown finger boxes
it met, were off by 0.5 to 5 mm here (the sphere's top 5 mm above the cylinder's, an edge 1.4 mm further
out), and a plain capsule's cap would put the puck's top 25 mm too high.
"""

from __future__ import annotations

import envs  # noqa: F401  (sets the CPU XLA flag before any JAX computation)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.fetch import make_fetch
from envs.fetch import model as fm

DIST_TOL = 2e-5  # m; see the module docstring
MARGIN = 1e-3  # the hand-puck pairs' margin (the original's finger margin): contacts are reported inside it


def _c_distance(model, data, finger: str, puck: str, distmax: float = 0.05) -> float:
    return float(mujoco.mj_geomDistance(model, data, model.geom(finger).id, model.geom(puck).id, distmax, None))


def _placements(orig, setup):
    """Puck centre positions (world) around the closed hand, each with the gap s it is meant to leave."""
    data = mujoco.MjData(orig)
    data.qpos[:] = setup.qpos
    mujoco.mj_forward(orig, data)
    r_finger = orig.geom(fm.FINGER_GEOMS[0])
    centre = data.geom_xpos[r_finger.id]
    half = r_finger.size  # (vertical, y, x) half extents: the box's local axes are world -z, y, x
    bottom = centre[2] - half[0]
    radius, half_h = orig.geom(fm.OBJECT_GEOM).size[:2]
    out = []
    for s in (-4e-4, 3e-4, 8e-4, 3e-3):
        # beside the front (+x) face of the right finger, the puck centre at the finger's mid-width
        out.append(("front face", s, centre + [half[2] + radius + s, 0.0, -0.01]))
        # at the right finger's outer front vertical edge, 30 degrees round the puck
        edge = centre + [half[2], half[1], 0.0]
        d = np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0.0])
        out.append(("vertical edge", s, edge + (radius + s) * d + [0.0, 0.0, -0.01]))
        if s < 0:
            continue  # the flat end is taken within `CapsuleAsCylinder.END_DEPTH` (1 mm) of it: the tilted
            # finger's corner already dips 0.66 mm below its centre, so s = -0.4 mm would be 1.06 mm deep
        # under the finger's bottom face: the puck's top face s below it, the finger over the disc's middle
        out.append(("under, middle", s, np.array([centre[0], centre[1], bottom - half_h - s])))
        # the same with the finger over the disc's rim (the capsule's cap would be 2.5 cm higher there)
        out.append(("under, rim", s, np.array([centre[0] + 0.02, centre[1], bottom - half_h - s])))
    return out


@pytest.fixture(scope="module")
def measured():
    env = make_fetch("Slide", puck_hand="cylinder")
    orig = fm.original_model("Slide")
    setup = fm.env_setup(orig, "Slide")
    places = _placements(orig, setup)
    m = env.mj_model
    qadr = int(m.joint(fm.OBJECT_JOINT).qposadr[0])

    qpos = np.stack([setup.qpos.copy() for _ in places])
    for i, (_, _, p) in enumerate(places):
        qpos[i, qadr:qadr + 3] = p
    base = env.reset_to(jnp.zeros(2), jnp.zeros(3)).data
    data = jax.vmap(lambda q: base.replace(qpos=q))(jnp.asarray(qpos, base.qpos.dtype))
    contact = jax.jit(jax.vmap(lambda d: env.substep.forward(d)._impl.contact))(data)
    dist, g1, g2 = (np.asarray(x) for x in (contact.dist, contact.geom1, contact.geom2))

    cyl = int(m.geom(fm.PUCK_HAND_GEOM).id)
    rows = []
    cdata = mujoco.MjData(orig)
    for i, (what, s, _) in enumerate(places):
        cdata.qpos[:] = qpos[i]
        mujoco.mj_forward(orig, cdata)
        for finger in fm.FINGER_GEOMS:
            copy = int(m.geom(finger + fm.PUCK_HAND_COPY).id)
            pair = ((g1[i] == copy) & (g2[i] == cyl)) | ((g1[i] == cyl) & (g2[i] == copy))
            ours = float(dist[i][pair].min()) if pair.any() else np.inf
            rows.append((what, s, finger, ours, _c_distance(orig, cdata, finger, fm.OBJECT_GEOM)))
    return rows


@pytest.mark.slow  # builds and compiles MJX FetchSlide's contacts (~45 s); the model edits stay in the smoke tier below
def test_placements_reach_the_cases_they_name(measured):
    """The set-up itself: C's distances span penetration, the margin band and out of reach."""
    c = np.array([r[4] for r in measured])
    assert (c < 0).any() and ((c > 0) & (c < MARGIN)).any() and (c > 2 * MARGIN).any()


def _rim_tolerance() -> float:
    """Under the flat end near the rim our distance is the box's lowest point's (`CapsuleAsCylinder`'s
    separation along the axis), C's the lowest point over the disc. The hand hangs tilted in the setup state
    (its weld sags), so the finger's bottom face slopes: the two differ by at most the face's width times the
    slope's sine (1.35 mm for the 2.9 degree tilt measured here), and ours is the deeper (a lower bound)."""
    orig = fm.original_model("Slide")
    setup = fm.env_setup(orig, "Slide")
    data = mujoco.MjData(orig)
    data.qpos[:] = setup.qpos
    mujoco.mj_forward(orig, data)
    g = orig.geom(fm.FINGER_GEOMS[0])
    down = data.geom_xmat[g.id].reshape(3, 3)[:, 0]  # the box's long (vertical) axis
    tilt = np.sqrt(max(1.0 - down[2] ** 2, 0.0))
    return 2.0 * float(max(g.size[1], g.size[2])) * tilt + DIST_TOL


@pytest.mark.slow  # builds and compiles MJX FetchSlide's contacts (~45 s); the model edits stay in the smoke tier below
def test_hand_puck_contact_distance_is_the_cylinders(measured):
    """Side (face and vertical edge) and flat-end contacts: C's distance to `DIST_TOL`; at the rim under the
    end, a lower bound of it within `_rim_tolerance`."""
    checked = 0
    rim_tol = _rim_tolerance()
    for what, s, finger, ours, c in measured:
        if c < MARGIN - DIST_TOL:
            bound = rim_tol if what == "under, rim" else DIST_TOL
            print(f"\nfidelity slide contact {what} s={s:+.4f} {finger[7:8]}: ours {ours:+.6f} m, C {c:+.6f} m, "
                  f"diff {abs(ours - c):.1e} (bound {bound:.1e})", end="")
            if what == "under, rim":
                assert ours <= c + DIST_TOL and c - ours <= bound, (what, s, finger, ours, c)
            else:
                assert abs(ours - c) <= bound, (what, s, finger, ours, c)
            checked += 1
    assert checked >= 8
    assert any(w.startswith("under") and c < 0 for w, _, _, _, c in measured)  # an end penetrated


def test_puck_hand_option_is_checked():
    with pytest.raises(ValueError, match="puck_hand"):
        fm.check_puck_hand("cube")
    with pytest.raises(ValueError, match="only FetchSlide"):
        fm.check_puck_hand("cylinder", "Push")
    assert fm.puck_hand_cylinder(fm.mjx_model("Slide", 4, 8)) is None  # the default sphere needs no fix


@pytest.mark.slow  # builds and compiles MJX FetchSlide's contacts (~45 s); the model edits stay in the smoke tier below
def test_no_contact_where_the_cylinder_is_out_of_reach(measured):
    """Where C's finger and cylinder are more than the margin apart, none of our pair's contacts is active
    (the capsule's cap, 2.5 cm above the cylinder's top, is what this catches)."""
    for what, s, finger, ours, c in measured:
        if c > MARGIN + DIST_TOL:
            assert ours > MARGIN, (what, s, finger, ours, c)


@pytest.mark.parametrize("shape", fm.PUCK_HAND_SHAPES)
def test_hand_puck_pairs_use_margin_free_copies_of_the_hand_boxes(shape):
    """The default too: the pairs' hand side is a copy of each finger / palm box without margin, so that
    `BoxBoxContacts` (which grows margin-carrying boxes for detection) leaves it alone; the pair keeps the
    original's 1 mm margin. Found in issue 30: the grown boxes' edges turned edge strikes by 3-4 degrees."""
    m = fm.mjx_model("Slide", 4, 8, puck_hand=shape)
    puck = m.geom(fm.PUCK_HAND_GEOM).id
    hands = set()
    for i in range(m.npair):
        g1, g2 = int(m.pair_geom1[i]), int(m.pair_geom2[i])
        assert puck in (g1, g2)
        hand = g1 if g2 == puck else g2
        name = m.geom(hand).name
        assert name.endswith(fm.PUCK_HAND_COPY), name
        box = m.geom(name[: -len(fm.PUCK_HAND_COPY)])
        assert m.geom_margin[hand] == 0 and m.pair_margin[i] == box.margin[0] == MARGIN
        np.testing.assert_array_equal(m.geom_size[hand], box.size)
        np.testing.assert_array_equal(m.geom_pos[hand], box.pos)
        assert m.geom_bodyid[hand] == box.bodyid[0] and m.geom_contype[hand] == m.geom_conaffinity[hand] == 0
        hands.add(name)
    assert hands == {n + fm.PUCK_HAND_COPY for n in fm.FINGER_GEOMS + (fm.PALM_GEOM,)}
