"""URDF as robot input (robocal.urdf_in): the chain, its DH model, bad input, and the CLI / wizard wiring."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from procutil import run_module

from robocal.export.urdf import to_urdf
from robocal.io import write_csv
from robocal.kinematics import PRESETS, RobotModel, fk, frames, get_robot, perturbed
from robocal.sim import make_rig
from robocal.urdf_dh import DhOfChain, UrdfRobot, chain_to_dh, dh_of_chain, load_urdf
from robocal.urdf_in import chain_fk, parse_urdf

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
_spec = importlib.util.spec_from_file_location("make_ros_urdf", DATA / "make_ros_urdf.py")
assert _spec is not None and _spec.loader is not None
gen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gen)

ROS_FILES = {"UR5": DATA / "UR5.urdf", "HSR-JR680": DATA / "HSR-JR680.urdf"}


def _q(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-180.0, 180.0, (n, 6))


def _own_fk(g: DhOfChain, q: np.ndarray) -> np.ndarray:
    """Base · Π RotZ(θoff+q)·TransZ(d)·TransX(a)·RotX(α)·RotY(β) · Tool, composed here (N, 4, 4)."""
    n = q.shape[0]
    T = np.broadcast_to(g.base, (n, 4, 4)).copy()
    for i in range(6):
        t = np.radians(q[:, i] + g.theta_offset_deg[i])
        al, be = math.radians(g.alpha_deg[i]), math.radians(g.beta_deg[i])
        A = np.zeros((n, 4, 4))
        Rz = np.zeros((n, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = np.cos(t), -np.sin(t), np.sin(t), np.cos(t), 1
        Rx = np.array([[1, 0, 0], [0, math.cos(al), -math.sin(al)], [0, math.sin(al), math.cos(al)]])
        Ry = np.array([[math.cos(be), 0, math.sin(be)], [0, 1, 0], [-math.sin(be), 0, math.cos(be)]])
        A[:, :3, :3] = Rz @ Rx @ Ry
        A[:, :3, 3] = Rz @ np.array([g.a_mm[i], 0.0, g.d_mm[i]])
        A[:, 3, 3] = 1.0
        T = T @ A
    return T @ g.tool


def model_of(r: UrdfRobot) -> RobotModel:
    return RobotModel(**r.model_fields())


def _model_fk_in_root(r: UrdfRobot, q: np.ndarray) -> np.ndarray:
    """The converted RobotModel's TCP pose: in the URDF root link (its base is DH frame 0 there)."""
    return fk(model_of(r), q)


def _close(T1: np.ndarray, T2: np.ndarray) -> None:
    assert np.abs(T1[:, :3, 3] - T2[:, :3, 3]).max() < 1e-9  # mm
    assert np.abs(T1[:, :3, :3] - T2[:, :3, :3]).max() < 1e-12  # tool axes


@pytest.mark.parametrize("preset", list(ROS_FILES))
def test_ros_style_urdf_is_the_preset(preset: str) -> None:
    """The ROS-style file (joints about x/y, base link below joint 1, flange/tool0 fixed) gives the preset's FK."""
    r = load_urdf(ROS_FILES[preset])
    q = _q(500, 1)
    T = chain_fk(r.chain, q)
    _close(T, _model_fk_in_root(r, q))
    _close(T, np.linalg.inv(gen.ROOT_IN_F0) @ fk(PRESETS[preset], q))
    assert r.chain.root_link == "base_link" and r.chain.tool_link == "tool0" and r.chain.flange_link == "flange"
    assert np.array_equal(r.limits_deg, np.tile([-360.0, 360.0], (6, 1)))
    # the same table in a frame 0 turned 180° about z (the root's x), 20 mm lower: α and a change sign
    p = PRESETS[preset]
    assert np.allclose(model_of(r).alpha_deg, -p.alpha_deg, atol=1e-12) and np.allclose(model_of(r).a_mm, -p.a_mm, atol=1e-9)
    assert np.allclose(model_of(r).d_mm, p.d_mm + [20, 0, 0, 0, 0, 0], atol=1e-9)
    assert np.allclose(model_of(r).theta_offset_deg, 0, atol=1e-12) and np.allclose(r.dh.base, np.eye(4), atol=1e-15)
    assert np.allclose(model_of(r).tool_rpy_deg, [0, 0, 180]) and np.allclose(model_of(r).tool_xyz_mm, 0)


def test_ros_style_files_are_reproducible() -> None:
    assert ROS_FILES["UR5"].read_text() == gen.ur5()
    assert ROS_FILES["HSR-JR680"].read_text() == gen.hsr()


@pytest.mark.parametrize("preset", list(ROS_FILES))
def test_reader_agrees_with_yourdfpy(preset: str) -> None:
    """The chain as a maintained URDF library reads it (yourdfpy): the reader is not checked against itself."""
    yourdfpy = pytest.importorskip("yourdfpy")
    r = load_urdf(ROS_FILES[preset])
    y = yourdfpy.URDF.load(str(ROS_FILES[preset]), load_meshes=False, load_collision_meshes=False)
    q = _q(20, 2)
    T = chain_fk(r.chain, q)
    for k in range(len(q)):
        y.update_cfg(dict(zip(r.chain.joint_names, np.radians(q[k]), strict=True)))
        Ty = y.get_transform("tool0", "base_link")
        assert np.abs(Ty[:3, 3] * 1000.0 - T[k, :3, 3]).max() < 1e-9
        assert np.abs(Ty[:3, :3] - T[k, :3, :3]).max() < 1e-12


def _random_model(seed: int) -> RobotModel:
    """A calibrated-looking robot: a preset with DH errors (α2 ≠ 0 at the parallel pair), θ offsets and a tool."""
    rng = np.random.default_rng(seed)
    base = list(PRESETS.values())[seed % len(PRESETS)]
    delta = np.concatenate([rng.normal(0, 0.3, 6), rng.normal(0, 2.0, 12), rng.uniform(-80, 80, 6)])
    m = perturbed(base, delta)
    return RobotModel(name="r", alpha_deg=m.alpha_deg, a_mm=m.a_mm, d_mm=m.d_mm, theta_offset_deg=m.theta_offset_deg,
                      tool_xyz_mm=rng.normal(0, 80, 3), tool_rpy_deg=rng.uniform(-170, 170, 3))


@pytest.mark.parametrize("seed", range(6))
def test_robocal_export_round_trip(seed: int, tmp_path: Path) -> None:
    """robocal's own URDF export read back: the same FK (exactly), joint limits as written."""
    m = _random_model(seed)
    lim = np.array([[-170.0, 170.0], [-90, 150], [-200, 80], [-190, 190], [-125, 125], [-360, 360]])
    path = tmp_path / "robot.urdf"
    path.write_text(to_urdf(m, tool=m.tool_transform(), limits_deg=lim))
    r = load_urdf(path)
    q = _q(300, seed)
    _close(chain_fk(r.chain, q), fk(m, q))
    _close(_model_fk_in_root(r, q), fk(m, q))
    assert np.allclose(r.limits_deg, lim, atol=1e-12) and r.chain.tool_link == "tcp"
    assert np.all(np.abs(model_of(r).theta_offset_deg) <= 90.0 + 1e-9)
    assert get_robot(str(path)).to_dict() == model_of(r).to_dict()


@pytest.mark.parametrize("seed", range(8))
def test_random_ros_frames(seed: int, tmp_path: Path) -> None:
    """Any link frames on the joint axes (axes ±x, ±y, z; spins; shifts along the axis; a general root)."""
    rng = np.random.default_rng(100 + seed)
    m = _random_model(seed)
    axes = list(rng.choice(list(gen.ONTO_Z), 6))
    root = gen.rot("x", rng.uniform(-180, 180)) @ gen.rot("y", rng.uniform(-90, 90)) @ gen.trans(*rng.normal(0, 300, 3))
    text = gen.ros_urdf(m, [f"l{i}" for i in range(6)], axes, list(rng.uniform(-180, 180, 6)),
                        list(rng.normal(0, 200, 6)), root_in_f0=root)
    path = tmp_path / "r.urdf"
    path.write_text(text)
    r = load_urdf(path)
    q = _q(300, seed)
    T = chain_fk(r.chain, q)
    _close(T, _model_fk_in_root(r, q))
    _close(T, np.linalg.inv(root) @ frames(m, q)[:, -1])  # tool0 = DH frame 6 of m (the generator leaves out its tool)
    _close(T, _own_fk(dh_of_chain(r.chain), q))


def test_tilted_parallel_axes_are_hayati_beta() -> None:
    """Joint 3's axis tilted 0.3° about y of frame 2 (not representable in standard DH without a far normal):
    dh_of_chain finds β2 = 0.3°, d2 = 0, and its frames compose to the URDF's FK."""
    m = PRESETS["HSR-JR680"]
    text = gen.ros_urdf(m, [f"l{i}" for i in range(6)], ["0 0 1", "0 1 0", "0 1 0", "1 0 0", "0 1 0", "1 0 0"],
                        [0.0] * 6, [0.0] * 6, root_in_f0=np.eye(4), beta_deg=[0, 0.3, 0, 0, 0, 0])
    chain = parse_urdf(text.encode(), "tilted.urdf")
    g = dh_of_chain(chain)
    assert abs(g.beta_deg[1] - 0.3) < 1e-12 and np.allclose(np.delete(g.beta_deg, 1), 0, atol=1e-12)
    assert abs(g.d_mm[1]) < 1e-9
    q = _q(300, 5)
    _close(chain_fk(chain, q), _own_fk(g, q))
    m = model_of(chain_to_dh(chain, "tilted.urdf"))
    _close(fk(m, q), chain_fk(chain, q))
    assert m.parallel_links() == (1,) and m.beta_deg[1] == pytest.approx(0.3, abs=1e-12)


def test_continuous_joint_has_no_limits(tmp_path: Path) -> None:
    """A continuous joint reads as ±inf; the robot JSON then carries no limits_deg (it needs all six)."""
    path = tmp_path / "c.urdf"
    path.write_text(ROS_FILES["UR5"].read_text().replace('<joint name="wrist_3_link_joint" type="revolute">',
                                                         '<joint name="wrist_3_link_joint" type="continuous">'))
    r = load_urdf(path)
    assert np.array_equal(r.limits_deg[5], [-np.inf, np.inf]) and np.all(np.isfinite(r.limits_deg[:5]))
    assert r.limits_json() == {} and load_urdf(ROS_FILES["UR5"]).limits_json()["limits_deg"][0] == [-360.0, 360.0]


# ------------------------------------------------------------------------------------------------- bad input

UR5_TEXT = ROS_FILES["UR5"].read_text() if ROS_FILES["UR5"].exists() else ""


def _edit(old: str, new: str, count: int = 1) -> str:
    assert UR5_TEXT.count(old) >= 1, old
    return UR5_TEXT.replace(old, new, count)


J6 = '<joint name="wrist_3_link_joint" type="revolute">'
BAD = {
    "five joints": (_edit(J6, '<joint name="wrist_3_link_joint" type="fixed">'),
                    r"5 moving \(revolute/continuous\) joints \('shoulder_link_joint', .*exactly 6"),
    "seven joints": (_edit("</robot>", '<link name="extra"/><joint name="j7" type="continuous"><parent link="tool0"/>'
                           '<child link="extra"/></joint></robot>'), r"7 moving \(revolute/continuous\) joints"),
    "prismatic": (_edit(J6, '<joint name="wrist_3_link_joint" type="prismatic">'),
                  r"line \d+: joint 'wrist_3_link_joint' is prismatic; robocal calibrates arms of revolute joints"),
    "mimic": (_edit(J6, J6 + '<mimic joint="wrist_2_link_joint"/>'), r"line \d+: joint 'wrist_3_link_joint' is a mimic"),
    "two parents": (_edit("</robot>", '<joint name="strut" type="fixed"><parent link="base_link"/>'
                          '<child link="forearm_link"/></joint></robot>'),
                    r"line \d+: link 'forearm_link' has two parent joints \('forearm_link_joint' and 'strut'\): a closed"),
    "several chains": (_edit("</robot>", '<link name="a"/><link name="b"/><joint name="ab" type="fixed">'
                             '<parent link="a"/><child link="b"/></joint></robot>'),
                       r"several chains \(root links 'base_link', 'a'\)"),
    "branch": (_edit('<parent link="wrist_2_link"/>', '<parent link="wrist_1_link"/>'),
               r"line \d+: link 'wrist_1_link' branches into several chains of moving joints \(joints "
               r"'wrist_2_link_joint', 'wrist_3_link_joint'\)"),
    "tool branch": (_edit("</robot>", '<link name="cam"/><joint name="cam" type="fixed"><parent link="flange"/>'
                          '<child link="cam"/></joint><link name="cam2"/><joint name="cam2" type="fixed">'
                          '<parent link="flange"/><child link="cam2"/></joint></robot>').replace("tool0", "tool_a"),
                    r"link 'flange' after the last moving joint has several fixed children \('tool_a', 'cam', 'cam2'\)"),
    "zero axis": (_edit('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>'),
                  r"line \d+: joint 'upper_arm_link_joint' <axis xyz=\"0 0 0\">: a zero vector has no direction"),
    "broken xml": (UR5_TEXT[: len(UR5_TEXT) // 2], r"not well-formed XML \(line \d+, column \d+: "),
    "doctype": ('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY pw SYSTEM "file:///etc/passwd">]>\n'
                '<robot name="x">&pw;</robot>', r"line 2: <!DOCTYPE> declarations are refused"),
    "entity bomb": ('<?xml version="1.0"?><!ENTITY a "aaaaaaaa">' + UR5_TEXT[21:], r"line 1: <!ENTITY> declarations"),
    "xacro file": (_edit("<link name=", '<xacro:include filename="$(find ur_description)/urdf/ur.xacro"/>\n<link name=')
                   .replace("<robot ", '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" '),
                   r"line \d+: <xacro:include> is a xacro macro; expand it first"),
    "not urdf": ('<?xml version="1.0"?>\n<sdf version="1.6"/>', r"line 2: the root element is <sdf>, not <robot>"),
    "xacro": (_edit('rpy="0 1.5707963267948966 0"/>', 'rpy="0 ${pi/2} 0"/>'), r"line \d+: joint 'flange-tool0' <origin rpy=\"0 \$\{pi/2\} 0\">: "
              r"expected 3 finite numbers; expand xacro macros first"),
    "no limit": (_edit('<limit lower=', '<nolimit lower='),
                 r"line \d+: joint 'shoulder_link_joint' is revolute without <limit"),
    "bad limit": (_edit('lower="-6.283185307179586"', 'lower="7"'), r"<limit lower=\"7\" upper=\"6.28.*lower must be"),
    "unknown link": (_edit('<child link="tool0"/>', '<child link="tool1"/>'),
                     r"joint 'flange-tool0' names link 'tool1', which has no <link>"),
    "coincident axes": (gen.ros_urdf(perturbed(PRESETS["UR5"], np.r_[np.zeros(8), 392.25, np.zeros(15)]),
                                     [f"l{i}" for i in range(6)], ["0 1 0"] * 6, [0.0] * 6, [0.0] * 6),
                        r"joints 'l2_joint' and 'l3_joint' turn about the same line"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_urdf_one_line_naming_file_and_element(case: str, tmp_path: Path) -> None:
    text, msg = BAD[case]
    path = tmp_path / "robot.urdf"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        load_urdf(path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{path}: ")
    assert __import__("re").search(msg, line), line


def test_declaration_in_another_encoding_is_refused(tmp_path: Path) -> None:
    """The byte scan cannot see a UTF-16 DOCTYPE; the parser's handler refuses it before any entity is defined."""
    path = tmp_path / "robot.urdf"
    path.write_bytes(BAD["doctype"][0].replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-16"?>')
                     .encode("utf-16"))
    with pytest.raises(ValueError, match=r"robot.urdf: line 2: DOCTYPE/ENTITY declarations are refused"):
        load_urdf(path)


def test_bad_urdf_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"missing.urdf: file not found"):
        get_robot(str(tmp_path / "missing.urdf"))
    big = tmp_path / "big.urdf"
    big.write_bytes(b" " * 10_000_001)
    with pytest.raises(ValueError, match=r"big.urdf: file is 10.0 MB, larger than the limit"):
        load_urdf(big)


# ---------------------------------------------------------------------------------------------- CLI and wizard


@pytest.fixture(scope="module")
def ur5_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rig = make_rig(seed=3, robot=PRESETS["UR5"])
    ds, _ = rig.dataset(40, seed=3)
    path = tmp_path_factory.mktemp("urdf") / "ur5.csv"
    write_csv(ds, path)
    return path


def test_calibrate_with_urdf_matches_dh_table(ur5_csv: Path, tmp_path: Path) -> None:
    """The target: the same simulated data calibrated with --robot UR5.urdf and --robot UR5 give held-out RMSE
    within 10 % (the URDF's DH is the preset's in another frame 0, a gauge the planes and anchor absorb)."""
    tilted = tmp_path / "UR5-tilted-base.urdf"  # the root link turned 30°/−50°/20° and moved: a general base frame
    tilted.write_text(gen.ros_urdf(PRESETS["UR5"], [f"l{i}" for i in range(6)], ["0 0 1", "0 1 0", "0 1 0", "0 -1 0",
                                   "1 0 0", "0 1 0"], [0, 90, 0, 180, -90, 0], [0, 135.85, -119.7, 0, 0, 0],
                                   root_in_f0=gen.rot("x", 30.0) @ gen.rot("y", -50.0) @ gen.rot("z", 20.0)
                                   @ gen.trans(300.0, -200.0, 150.0)))
    assert get_robot(str(tilted)).has_base
    rmse = {}
    for robot in ("UR5", str(ROS_FILES["UR5"]), str(tilted)):
        out = tmp_path / f"{Path(robot).stem}.json"
        p = run_module("app.cli", "calibrate", str(ur5_csv), "--robot", robot, "--quiet", "--out", str(out), cwd=REPO)
        assert p.returncode == 0, p.stderr
        res = json.loads(out.read_text())
        rmse[robot] = res["metrics"]["test"]["rmse_mm"]
        assert res["metrics"]["test"]["rmse_mm"] < 0.5 * res["metrics"]["before"]["rmse_mm"]
    a, *others = rmse.values()
    assert all(abs(b - a) <= 0.1 * a for b in others), rmse
    # export with the URDF as --robot: its limits make revolute joints. (accuracy.gauge left out: main's export
    # refuses the tilt names in it, "unknown DH parameter 'beta2'", on every new RESULT.json — not this feature)
    res = json.loads((tmp_path / "UR5.json").read_text())
    res.get("accuracy", {}).pop("gauge", None)
    (tmp_path / "UR5.json").write_text(json.dumps(res))
    p = run_module("app.cli", "export", str(tmp_path / "UR5.json"), "--format", "urdf", "--robot",
                   str(ROS_FILES["UR5"]), "--gate", "0", cwd=REPO)
    assert p.returncode == 0, p.stderr
    assert p.stdout.count('type="revolute"') == 6 and 'lower="-6.283185307179586"' in p.stdout
    p = run_module("app.cli", "export", str(tmp_path / "UR5.json"), "--format", "urdf", "--robot", "UR5", cwd=REPO)
    assert p.returncode == 2 and "nominal alpha1 = 90 differs" in p.stderr  # the preset is not what was calibrated


@pytest.mark.parametrize("case", ["five joints", "doctype", "broken xml", "zero axis"])
def test_cli_bad_urdf_exits_2_with_one_line(case: str, ur5_csv: Path, tmp_path: Path, capsys) -> None:
    from app.cli import main

    path = tmp_path / "bad.urdf"
    path.write_text(BAD[case][0])
    assert main(["calibrate", str(ur5_csv), "--robot", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"robocal calibrate: error: {path}: ") and "Traceback" not in err


def test_wizard_upload_keeps_limits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from app import services

    monkeypatch.setenv("ROBOCAL_DATA", str(tmp_path))
    rd = services.robot_from_upload(ROS_FILES["UR5"].read_bytes(), "UR5.urdf")
    assert rd["limits_deg"] == [[-360.0, 360.0]] * 6 and RobotModel.from_dict(rd).to_dict() == model_of(load_urdf(ROS_FILES["UR5"])).to_dict()
    with pytest.raises(ValueError, match=r"^bad.urdf: not well-formed XML"):
        services.robot_from_upload(BAD["broken xml"][0].encode(), "bad.urdf")
    session, state = services.create_wizard_session(services.WizardState(operator="ann", robot=rd))
    from sessions import read_manifest

    assert read_manifest(session)["robot"]["limits_deg"] == [[-360.0, 360.0]] * 6
    assert state.robot_model().to_dict() == RobotModel.from_dict(rd).to_dict()
