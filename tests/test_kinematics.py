"""DH kinematics: eq. (1), presets, robot JSON, analytic Jacobians against finite differences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robocal.kinematics import (
    KIN_NAMES,
    PRESETS,
    RobotModel,
    fk,
    fk_batch,
    fk_jacobian,
    fk_points,
    frames,
    get_robot,
    load_robot,
    perturbed,
    save_robot,
)

GOOD = {"alpha_deg": 0, "a_mm": 0, "d_mm": 0, "theta_offset_deg": 0}


def dh_matrix(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Eq. (1) written out element by element (radians)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])


@pytest.mark.parametrize("name", list(PRESETS))
def test_fk_matches_eq1_product(name: str) -> None:
    m = PRESETS[name]
    rng = np.random.default_rng(1)
    q = rng.uniform(-170, 170, (7, 6))
    T = fk(m, q)
    for n in range(q.shape[0]):
        ref = np.eye(4)
        for i in range(6):
            ref = ref @ dh_matrix(np.radians(q[n, i] + m.theta_offset_deg[i]), m.d_mm[i], m.a_mm[i], np.radians(m.alpha_deg[i]))
        np.testing.assert_allclose(T[n], ref, atol=1e-9)


def test_hsr_jr680_table1_and_home_pose() -> None:
    m = PRESETS["HSR-JR680"]
    np.testing.assert_array_equal(m.alpha_deg, [-90, 0, 90, -90, 90, 0])
    np.testing.assert_array_equal(m.a_mm, [250, 900, -205, 0, 0, 0])
    np.testing.assert_array_equal(m.d_mm, [653.5, 0, 0, 1030.2, 0, 200.6])
    np.testing.assert_array_equal(m.theta_offset_deg, np.zeros(6))  # HSR-P joint readings are DH θ
    np.testing.assert_array_equal(m.home_deg, [0, -90, 180, 0, 90, 0])
    T = fk(m, m.home_deg)[0]
    # at Table I's θ column: arm stretched forward, tool pointing down
    np.testing.assert_allclose(T[:3, 3], [250 + 1030.2, 0, 653.5 + 900 + 205 - 200.6 + 0], atol=1e-6)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)


def _tilted(m: RobotModel) -> RobotModel:
    """The preset with tilts on every link, a tool and a base frame: every part of the chain non-trivial."""
    rng = np.random.default_rng(5)
    return RobotModel(name=m.name, alpha_deg=m.alpha_deg, a_mm=m.a_mm, d_mm=m.d_mm, theta_offset_deg=m.theta_offset_deg,
                      home_deg=m.home_deg, beta_deg=rng.normal(0, 0.5, 6), tool_xyz_mm=[5.0, -3.0, 120.0],
                      tool_rpy_deg=[2.0, -1.0, 30.0], base_xyz_mm=[100.0, -50.0, 300.0], base_rpy_deg=[1.0, -2.0, 45.0])


@pytest.mark.parametrize("name", list(PRESETS))
@pytest.mark.parametrize("tilted", [False, True])
def test_analytic_jacobian_matches_finite_differences(name: str, tilted: bool) -> None:
    m = _tilted(PRESETS[name]) if tilted else PRESETS[name]
    rng = np.random.default_rng(2)
    q = rng.uniform(-150, 150, (9, 6))
    p, z, Jp, Jz = fk_jacobian(m, q)
    assert Jp.shape == (9, 3, 30) and Jz.shape == (9, 3, 30)
    x, h = m.kin_params, 1e-5
    for k in range(30):
        e = np.zeros(30)
        e[k] = h
        p1, z1, _, _ = fk_jacobian(m.with_params(x + e), q)
        p0, z0, _, _ = fk_jacobian(m.with_params(x - e), q)
        np.testing.assert_allclose(Jp[:, :, k], (p1 - p0) / (2 * h), atol=1e-5, err_msg=KIN_NAMES[k])
        np.testing.assert_allclose(Jz[:, :, k], (z1 - z0) / (2 * h), atol=1e-8, err_msg=KIN_NAMES[k])


def test_batch_shapes_and_validation() -> None:
    m = PRESETS["UR5"]
    assert fk(m, np.zeros(6)).shape == (1, 4, 4)
    assert fk(m, np.zeros((5, 6))).shape == (5, 4, 4)
    with pytest.raises(ValueError, match=r"expected shape \(N, 6\)"):
        fk(m, np.zeros((5, 5)))


def test_robot_json_round_trip(tmp_path) -> None:
    m = PRESETS["PUMA560"]
    path = tmp_path / "r.json"
    save_robot(m, path)
    obj = json.loads(path.read_text())
    assert set(obj["dh"][0]) == {"alpha_deg", "a_mm", "d_mm", "theta_offset_deg"}
    back = load_robot(path)
    np.testing.assert_array_equal(back.params, m.params)
    assert get_robot(str(path)).name == "PUMA560"
    assert get_robot("hsr-jr680").name == "HSR-JR680"


@pytest.mark.parametrize(
    "obj, msg",
    [
        ([], "expected an object"),
        ({"name": "x"}, "missing key 'dh'"),
        ({"dh": [{}] * 5}, "list of 6 joints"),
        ({"dh": [{"alpha_deg": 0, "a_mm": 0, "d_mm": 0}] * 6}, r"dh\[0\] missing key 'theta_offset_deg'"),
        ({"dh": [{"alpha_deg": "x", "a_mm": 0, "d_mm": 0, "theta_offset_deg": 0}] * 6}, r"dh\[0\].alpha_deg must be a finite number"),
        # issue 14 items 11 and 15: every malformed field is one line naming the field
        ({"dh": [GOOD] * 6, "home_deg": {"a": 1}}, r"^r\.json: 'home_deg' must be a list of 6 finite joint angles \(deg\), got an object$"),
        ({"dh": [GOOD] * 6, "home_deg": [0, 0, 0]}, r"^r\.json: 'home_deg' must be a list of 6 .*, got a list of 3$"),
        ({"dh": [GOOD] * 6, "home_deg": [0, 0, "x", 0, 0, 0]}, r"^r\.json: 'home_deg' must be a list of 6"),
        ({"dh": [GOOD] * 6, "home_deg": [0, 0, 1e9, 0, 0, 0]}, r"^r\.json: 'home_deg' = .* is out of range \(\|q\| <= 720 deg\)$"),
        ({"dh": [{**GOOD, "alpha_deg": 1e308}] * 6}, r"^r\.json: dh\[0\]\.alpha_deg = 1e\+308 is out of range \(\|alpha_deg\| <= 360 deg\)$"),
        ({"dh": [{**GOOD, "d_mm": -2e5}] * 6}, r"^r\.json: dh\[0\]\.d_mm = -200000\.0 is out of range \(\|d_mm\| <= 100000 mm\)$"),
        ({"dh": [GOOD] * 5 + [[1, 2]]}, r"^r\.json: dh\[5\] must be an object, got a list of 2$"),
        ({"dh": {"a": 1}}, r"^r\.json: 'dh' must be a list of 6 joints, got an object$"),
        ({"dh": [{**GOOD, "a_mm": None}] * 6}, r"^r\.json: dh\[0\]\.a_mm must be a finite number, got null$"),
        ({"dh": [{**GOOD, "a_mm": True}] * 6}, r"^r\.json: dh\[0\]\.a_mm must be a finite number, got true$"),
        ({"dh": [GOOD] * 6, "name": 5}, r"^r\.json: 'name' must be a string, got 5$"),
        (None, r"^r\.json: expected an object with 'name' and 'dh', got null$"),
    ],
)
def test_robot_json_validation(obj, msg) -> None:
    with pytest.raises(ValueError, match=msg):
        RobotModel.from_dict(obj, where="r.json")


def test_load_robot_names_the_file_for_bad_bytes(tmp_path) -> None:
    p = tmp_path / "r.json"
    p.write_bytes(b'{"name": "\xff"}')
    with pytest.raises(ValueError, match=rf"^{p}: not UTF-8 text \(invalid start byte at byte 10\); save the robot JSON as UTF-8$"):
        load_robot(p)
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(PRESETS["UR5"].to_dict()).encode())  # a UTF-8 BOM is fine
    assert load_robot(p).name == "UR5"
    with pytest.raises(ValueError, match=rf"^{tmp_path}: is a directory"):
        load_robot(tmp_path)


def test_unknown_preset_message() -> None:
    with pytest.raises(ValueError, match="unknown robot preset 'KR6'"):
        get_robot("KR6")


def test_model_is_frozen() -> None:
    m = PRESETS["HSR-JR680"]
    with pytest.raises(AttributeError):
        m.name = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        m.a_mm[0] = 1.0


def _matrix_fk(m: RobotModel, q: np.ndarray) -> np.ndarray:
    """Base·Π RotZ(θ)·TransZ(d)·TransX(a)·RotX(α)·RotY(β)·Tool as explicit 4×4 products, one pose."""
    def rot(axis: int, deg: float) -> np.ndarray:
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(4)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    def trans(x: float, y: float, z: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = [x, y, z]
        return T

    T = m.base_transform()
    for i in range(6):
        T = T @ rot(2, q[i] + m.theta_offset_deg[i]) @ trans(0, 0, m.d_mm[i]) @ trans(m.a_mm[i], 0, 0) \
            @ rot(0, m.alpha_deg[i]) @ rot(1, m.beta_deg[i])
    return T @ m.tool_transform()


@pytest.mark.parametrize("name", list(PRESETS))
def test_tilt_base_and_tool_match_the_explicit_matrix_product(name: str) -> None:
    m = _tilted(PRESETS[name])
    q = np.random.default_rng(4).uniform(-170, 170, (5, 6))
    T = fk(m, q)
    for k in range(5):
        np.testing.assert_allclose(T[k], _matrix_fk(m, q[k]), atol=1e-9)
    p, z, _, _ = fk_jacobian(m, q)
    pb, zb = fk_points(m, q)
    np.testing.assert_allclose(p, T[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(z, T[:, :3, 2], atol=1e-12)
    np.testing.assert_allclose(pb, p, atol=1e-9)
    np.testing.assert_allclose(zb, z, atol=1e-12)
    np.testing.assert_allclose(frames(m, q)[:, -1] @ m.tool_transform(), T, atol=1e-9)
    # a population of models: each row its own tilt
    X = np.stack([m.kin_params, perturbed(m, np.r_[np.zeros(24), 0.3 * np.ones(6)]).kin_params])
    P, _ = fk_batch(X, q, m.tool_transform(), m.base_transform())
    np.testing.assert_allclose(P[1], fk_jacobian(m.with_params(X[1]), q)[0], atol=1e-9)


def test_a_tilt_at_zero_is_standard_dh_and_round_trips_through_json(tmp_path) -> None:
    m = PRESETS["UR5"]
    assert not m.has_tilt and "beta_deg" not in json.dumps(m.to_dict())  # standard DH files stay as they were
    assert m.parallel_links() == (1, 2)  # J2 ∥ J3 ∥ J4
    assert PRESETS["HSR-JR680"].parallel_links() == (1,)
    t = _tilted(m)
    save_robot(t, tmp_path / "t.json")
    back = load_robot(tmp_path / "t.json")
    np.testing.assert_array_equal(back.kin_params, t.kin_params)
    np.testing.assert_array_equal(back.base_transform(), t.base_transform())
    np.testing.assert_allclose(fk(back, m.home_deg), fk(t, m.home_deg), atol=1e-12)
    assert back.with_params(m.params).beta_deg.tolist() == t.beta_deg.tolist()  # a 24-vector keeps the tilts
    bad = t.to_dict()
    bad["dh"][2]["beta_deg"] = 120.0
    with pytest.raises(ValueError, match=r"dh\[2\]\.beta_deg = 120.0 is out of range"):
        RobotModel.from_dict(bad, where="r.json")
    bad["dh"][2]["beta_deg"] = "x"
    with pytest.raises(ValueError, match=r"r.json: dh\[2\]\.beta_deg must be a finite number"):
        RobotModel.from_dict(bad, where="r.json")
    bad = t.to_dict()
    bad["base"] = {"xyz_mm": [1, 2]}
    with pytest.raises(ValueError, match="'base.xyz_mm' must be a list of 3"):
        RobotModel.from_dict(bad, where="r.json")


def test_a_robot_whose_consecutive_axes_coincide_is_refused() -> None:
    d = PRESETS["UR5"].to_dict()
    d["dh"][1]["a_mm"] = 0.0  # joints 2 and 3 of the UR5 are parallel (α2 = 0): with a2 = 0 they are one line
    with pytest.raises(ValueError, match=r"^r\.json: dh\[1\]: joints 2 and 3 turn about the same line \(a_mm = 0, "
                                         r"alpha_deg = 0\): the model is degenerate"):
        RobotModel.from_dict(d, where="r.json")
    d["dh"][1]["alpha_deg"] = 180.0  # antiparallel is the same line
    with pytest.raises(ValueError, match="turn about the same line"):
        RobotModel.from_dict(d, where="r.json")
    d["dh"][1]["beta_deg"] = 0.3  # a tilt separates them
    RobotModel.from_dict({**d, "dh": [{**r, "beta_deg": r.get("beta_deg", 0.0)} for r in d["dh"]]}, where="r.json")
