"""Tests of the parameter records, the YAML library and the rpy helpers.

Covers :mod:`modrobot_ros.records` (validation of every field, immutability,
equality and hashing), :mod:`modrobot_ros.library` (``paper_table3.yaml``
against Table III of Giusti & Althoff 2015, ``paper_babac.yaml``, and the
errors of bad library/assembly files) and :func:`modrobot_ros.frames.rpy_to_matrix`
/ :func:`~modrobot_ros.frames.matrix_to_rpy`.

References are independent of the code under test: Table III's numbers are
typed in from the paper, inertia tensors are built here from principal moments
about the centre of mass and Steiner's theorem, and rotations are composed
from elementary rotation matrices written out below.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

if os.path.dirname(__file__) not in sys.path:  # harmless if conftest.py does it too
    sys.path.insert(0, os.path.dirname(__file__))

from random_modules import random_module, random_part  # noqa: E402

from modrobot_ros.errors import AssemblyError, ModRobotError, ValidationError  # noqa: E402
from modrobot_ros.frames import matrix_to_rpy, rpy_to_matrix  # noqa: E402
from modrobot_ros.library import load_assembly, load_library, make_record  # noqa: E402
from modrobot_ros.records import (JointParams, JointType, ModuleRecord,  # noqa: E402
                                  PartParams)

REPO = Path(__file__).resolve().parent.parent
TABLE3 = REPO / "config" / "modules" / "paper_table3.yaml"
BABAC = REPO / "config" / "assemblies" / "paper_babac.yaml"

EPS = np.finfo(float).eps
#: Rotation matrices from three sin/cos pairs and two products per entry:
#: each entry is off by a few ulps of 1; 10 eps covers the product chain.
ROT_TOL = 10 * EPS

UID = 0x1A2B
UID_HEX = "0x0000000000001a2b"  # the ``{uid:#018x}`` spelling the messages use

NONFINITE = (math.nan, math.inf, -math.inf)


# --------------------------------------------------------------------------- helpers

def steiner(mass: float, com: np.ndarray) -> np.ndarray:
    """m (|r|² I − r rᵀ): the parallel-axis term from the centre of mass to the origin."""
    com = np.asarray(com, dtype=float)
    return mass * (float(com @ com) * np.eye(3) - np.outer(com, com))


def valid_part(**overrides) -> dict:
    """Keyword arguments of a valid part (a Table III-like cylinder), with overrides."""
    kwargs = dict(a=0.01, alpha=0.2, p=-0.1, n=0.02, delta=0.3, mass=0.5,
                  com=np.array([0.0, 0.0, 0.05]),
                  inertia=np.diag([2.0e-3, 2.0e-3, 0.65e-3]))
    kwargs.update(overrides)
    return kwargs


def valid_joint(**overrides) -> dict:
    kwargs = dict(joint_type="revolute", delta=0.1, friction=3.0, position_min=-1.0,
                  position_max=1.0, velocity_max=2.0, effort_max=5.0)
    kwargs.update(overrides)
    return kwargs


def valid_entry() -> dict:
    """A valid module-library entry (module b of Table III with limits)."""
    part = {"a": 0.0, "alpha": 0.0, "p": -0.1, "n": 0.0, "delta": 0.0, "mass": 0.5,
            "com": [0.0, 0.0, 0.05], "inertia": [2.0e-3, 2.0e-3, 0.65e-3, 0.0, 0.0, 0.0]}
    return {"joint_type": "revolute",
            "proximal": dict(part),
            "distal": dict(part, com=[0.0, 0.0, -0.05]),
            "joint": {"delta": 0.0, "friction": 3.0,
                      "limits": {"position": [-3.0, 3.0], "velocity": 3.0, "effort": 20.0}}}


# Inertias about the connector origin built from principal moments about the
# centre of mass, mass 0.5 kg at com (0, 0, 0.05) m (Steiner adds
# 0.5·0.05² = 1.25e-3 kg·m² to ixx and iyy).
TRI_MASS, TRI_COM = 0.5, np.array([0.0, 0.0, 0.05])
#: Principal moments (1, 1, 3)e-3 about the com: 1 + 1 < 3 violates the
#: triangle inequality, yet the tensor about the origin, diag(2.25, 2.25, 3)e-3,
#: is PSD and does satisfy it (2.25 + 2.25 >= 3): only the com check catches it.
TRIANGLE_BAD = np.diag([1e-3, 1e-3, 3e-3]) + steiner(TRI_MASS, TRI_COM)
#: Principal moments (2, 2, 3)e-3 about the com: 2 + 2 >= 3, a valid body.
TRIANGLE_OK = np.diag([2e-3, 2e-3, 3e-3]) + steiner(TRI_MASS, TRI_COM)


def test_triangle_fixture_is_what_it_claims():
    """The bad tensor must look fine about the origin, or the test proves nothing."""
    eig = np.linalg.eigvalsh(TRIANGLE_BAD)
    assert eig[0] > 0 and eig[0] + eig[1] >= eig[2]


# --------------------------------------------------------------------------- PartParams

def _part_cases():
    cases = []
    # Non-finite scalars: every scalar field, NaN and ±inf.
    for name in ("a", "alpha", "p", "n", "delta", "mass"):
        for bad in NONFINITE:
            cases.append(pytest.param({name: bad}, f"{name} (=", id=f"{name}={bad}"))
    # Non-finite entries of the arrays: each com entry, a diagonal and an off-diagonal
    # inertia entry (kept symmetric, so only finiteness can fail).
    for k in range(3):
        for bad in NONFINITE:
            com = np.array([0.0, 0.0, 0.05])
            com[k] = bad
            cases.append(pytest.param({"com": com}, "com (=", id=f"com[{k}]={bad}"))
    for (i, j) in ((0, 0), (1, 2)):
        for bad in NONFINITE:
            inertia = np.diag([2.0e-3, 2.0e-3, 0.65e-3])
            inertia[i, j] = inertia[j, i] = bad
            cases.append(pytest.param({"inertia": inertia}, "inertia (=",
                                      id=f"inertia[{i},{j}]={bad}"))
    cases += [
        # Sign of the mass.
        pytest.param({"mass": -0.5}, "mass (=-0.5) must be >= 0", id="mass<0"),
        pytest.param({"mass": -1e-300}, "mass (=", id="mass=-tiny"),
        # Wrong types: bools and strings are not numbers, even if Python could coerce them.
        pytest.param({"a": True}, "a (=True) must be a number", id="a=bool"),
        pytest.param({"mass": "0.5"}, "mass (='0.5') must be a number", id="mass=str"),
        pytest.param({"alpha": None}, "alpha (=None) must be a number", id="alpha=None"),
        # Wrong array shapes.
        pytest.param({"com": [0.0, 0.05]}, "com has shape (2,)", id="com-shape"),
        pytest.param({"com": "abc"}, "com (=", id="com-not-numeric"),
        pytest.param({"inertia": np.eye(2)}, "inertia has shape (2, 2)", id="inertia-shape"),
        # Symmetry: an ixy/iyx mismatch far above the 1e-6·trace rounding allowance.
        pytest.param({"inertia": np.diag([2e-3, 2e-3, 0.65e-3])
                      + np.triu(np.full((3, 3), 1e-4), 1)},
                     "must be symmetric", id="inertia-asymmetric"),
        # Positive semi-definiteness about the origin: a negative principal moment.
        pytest.param({"inertia": np.diag([2e-3, 2e-3, -0.65e-3])}, "positive semi-definite",
                     id="inertia-not-psd"),
        pytest.param({"inertia": np.array([[2e-3, 3e-3, 0], [3e-3, 2e-3, 0], [0, 0, 1e-3]])},
                     "positive semi-definite", id="inertia-not-psd-offdiag"),
        # Triangle inequality about the com (see TRIANGLE_BAD).
        pytest.param({"mass": TRI_MASS, "com": TRI_COM, "inertia": TRIANGLE_BAD},
                     "triangle inequality", id="inertia-triangle-about-com"),
        # PSD about the origin but too small for 0.5 kg at 0.05 m: the tensor about
        # the com would be diag(1e-4 - 1.25e-3, ...) < 0.
        pytest.param({"mass": 0.5, "com": TRI_COM, "inertia": np.diag([1e-4, 1e-4, 1e-4])},
                     "too small for mass", id="inertia-too-small-for-com"),
        # A point mass off the origin with a zero tensor: impossible.
        pytest.param({"mass": 1.0, "com": [0.1, 0.0, 0.0], "inertia": np.zeros((3, 3))},
                     "too small for mass", id="inertia-zero-with-offset-mass"),
    ]
    return cases


@pytest.mark.parametrize("override, expected", _part_cases())
def test_part_rejects_invalid_field(override, expected):
    with pytest.raises(ValidationError) as info:
        PartParams(**valid_part(**override))
    assert expected in str(info.value)
    # The project error is also the builtin it refines.
    assert isinstance(info.value, ValueError) and isinstance(info.value, ModRobotError)


@pytest.mark.parametrize("override", [
    # Valid edge cases.
    pytest.param({}, id="table3-like"),
    pytest.param({"mass": TRI_MASS, "com": TRI_COM, "inertia": TRIANGLE_OK}, id="triangle-ok"),
    pytest.param({"mass": 0.0, "com": np.zeros(3), "inertia": np.zeros((3, 3))}, id="massless"),
    # A thin rod along z about its end: principal moments about the com (I, I, 0),
    # exactly on the triangle boundary (I + 0 = I) and on the PSD boundary.
    pytest.param({"mass": 1.0, "com": [0.0, 0.0, 0.1],
                  "inertia": np.diag([1e-3, 1e-3, 0.0]) + steiner(1.0, [0.0, 0.0, 0.1])},
                 id="thin-rod-boundary"),
    # Integers and numpy scalars are numbers.
    pytest.param({"a": 1, "mass": np.float32(0.5), "p": np.int64(0)}, id="int-and-numpy-scalars"),
])
def test_part_accepts_valid(override):
    part = PartParams(**valid_part(**override))
    assert isinstance(part.a, float) and isinstance(part.mass, float)
    assert part.com.dtype == np.float64 and part.com.shape == (3,)
    assert part.inertia.dtype == np.float64 and part.inertia.shape == (3, 3)


@pytest.mark.parametrize("seed", range(20), ids=lambda s: f"seed{s}")
def test_part_accepts_random_valid_inertias(seed):
    """Bodies built from com principal moments that obey the triangle inequality pass."""
    rng = np.random.default_rng(seed)
    mass = float(rng.uniform(0.01, 5.0))
    com = rng.uniform(-0.2, 0.2, 3)
    # Moments of a random box: m(b²+c²)/3 etc. always satisfy I1 + I2 >= I3.
    h2 = rng.uniform(0.01, 0.2, 3) ** 2
    moments = mass / 3 * np.array([h2[1] + h2[2], h2[0] + h2[2], h2[0] + h2[1]])
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    inertia = rot @ np.diag(moments) @ rot.T + steiner(mass, com)
    part = PartParams(mass=mass, com=com, inertia=inertia)
    # Stored symmetrised; the input was symmetric up to rounding (~eps·|I|).
    np.testing.assert_allclose(part.inertia, inertia, rtol=0, atol=10 * EPS * np.abs(inertia).max())
    assert np.array_equal(part.inertia, part.inertia.T)


# --------------------------------------------------------------------------- JointParams

def _joint_cases():
    cases = []
    # Non-finite scalars: every number of the joint.
    for name in ("delta", "friction", "position_min", "position_max", "velocity_max",
                 "effort_max"):
        for bad in NONFINITE:
            # -inf position_min / +inf position_max keep min < max, so only finiteness fails.
            cases.append(pytest.param({name: bad}, f"joint.{name} (=", id=f"{name}={bad}"))
    cases += [
        # Signs and orderings.
        pytest.param({"friction": -0.1}, "joint.friction (=-0.1) must be >= 0", id="friction<0"),
        pytest.param({"position_min": 1.0, "position_max": 1.0}, "position_min (=1.0) must be <",
                     id="limits-equal"),
        pytest.param({"position_min": 2.0, "position_max": 1.0}, "position_min (=2.0) must be <",
                     id="limits-reversed"),
        pytest.param({"velocity_max": 0.0}, "joint.velocity_max (=0.0) must be > 0", id="vel=0"),
        pytest.param({"velocity_max": -1.0}, "joint.velocity_max (=-1.0) must be > 0", id="vel<0"),
        pytest.param({"effort_max": 0.0}, "joint.effort_max (=0.0) must be > 0", id="effort=0"),
        pytest.param({"effort_max": -5.0}, "joint.effort_max (=-5.0) must be > 0", id="effort<0"),
        # Joint type.
        pytest.param({"joint_type": "spherical"}, "joint_type (='spherical') must be one of",
                     id="type-unknown"),
        pytest.param({"joint_type": "Revolute"}, "joint_type (='Revolute')", id="type-case"),
        pytest.param({"joint_type": ""}, "joint_type (='')", id="type-empty"),
        pytest.param({"joint_type": None}, "joint_type (=None)", id="type-None"),
        # Wrong types of numbers.
        pytest.param({"friction": True}, "joint.friction (=True) must be a number", id="bool"),
        pytest.param({"effort_max": "5"}, "joint.effort_max (='5') must be a number", id="str"),
    ]
    return cases


@pytest.mark.parametrize("override, expected", _joint_cases())
def test_joint_rejects_invalid_field(override, expected):
    with pytest.raises(ValidationError) as info:
        JointParams(**valid_joint(**override))
    assert expected in str(info.value)


@pytest.mark.parametrize("joint_type", ["revolute", "prismatic", JointType.PRISMATIC])
def test_joint_accepts_valid(joint_type):
    joint = JointParams(**valid_joint(joint_type=joint_type, friction=0.0))
    assert joint.joint_type is JointType(joint_type)


# --------------------------------------------------------------------------- ModuleRecord

def _record(**overrides) -> ModuleRecord:
    kwargs = dict(uid=UID, type_name="b", proximal=PartParams(**valid_part()),
                  joint=JointParams(**valid_joint()), distal=PartParams(**valid_part()))
    kwargs.update(overrides)
    return ModuleRecord(**kwargs)


@pytest.mark.parametrize("override, expected", [
    # uid: a non-negative 64-bit integer, and bool is not an integer here.
    pytest.param({"uid": -1}, "uid (=-1) must be in [0, 2**64 - 1]", id="uid<0"),
    pytest.param({"uid": 2**64}, f"uid (={2**64}) must be in", id="uid=2**64"),
    pytest.param({"uid": True}, "uid (=True) must be an integer", id="uid=True"),
    pytest.param({"uid": False}, "uid (=False) must be an integer", id="uid=False"),
    pytest.param({"uid": 1.0}, "uid (=1.0) must be an integer", id="uid=float"),
    pytest.param({"uid": "16"}, "uid (='16') must be an integer", id="uid=str"),
    # type_name: 1..16 characters of [A-Za-z0-9_.-].
    pytest.param({"type_name": ""}, "type_name (='')", id="name-empty"),
    pytest.param({"type_name": "x" * 17}, f"type_name (='{'x' * 17}')", id="name-17"),
    pytest.param({"type_name": "modul\u00e9"}, "type_name (='modul\u00e9')", id="name-non-ascii"),
    pytest.param({"type_name": "a b"}, "type_name (='a b')", id="name-space"),
    pytest.param({"type_name": "a\tb"}, "type_name (='a\\tb')", id="name-tab"),
    pytest.param({"type_name": "a/b"}, "type_name (='a/b')", id="name-slash"),
    pytest.param({"type_name": 7}, "type_name (=7)", id="name-int"),
    # Parts of the wrong class.
    pytest.param({"proximal": valid_part()}, "proximal must be a PartParams", id="proximal-dict"),
    pytest.param({"joint": PartParams()}, "joint must be a JointParams", id="joint-part"),
])
def test_module_rejects_invalid_field(override, expected):
    with pytest.raises(ValidationError) as info:
        _record(**override)
    assert expected in str(info.value)
    if "uid" not in override:
        assert UID_HEX in str(info.value)


@pytest.mark.parametrize("override", [
    pytest.param({"uid": 0}, id="uid=0"),
    pytest.param({"uid": 2**64 - 1}, id="uid=max"),
    pytest.param({"uid": np.uint64(2**64 - 1)}, id="uid=np.uint64"),
    pytest.param({"type_name": "x" * 16}, id="name-16"),
    pytest.param({"type_name": "A-z_0.9"}, id="name-all-classes"),
])
def test_module_accepts_valid(override):
    rec = _record(**override)
    assert isinstance(rec.uid, int)
    assert rec.uid_hex == f"0x{rec.uid:016x}"


def _set(d: dict, path: tuple, value) -> dict:
    node = d
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return d


def _yaml_cases():
    cases = []
    # Non-finite values in every part field, on both sides.
    for side in ("proximal", "distal"):
        for name in ("a", "alpha", "p", "n", "delta", "mass"):
            cases.append(pytest.param((side, name), math.nan, f"{side}.{name} (=",
                                      id=f"{side}.{name}=nan"))
        cases += [
            pytest.param((side, "mass"), math.inf, f"{side}.mass (=inf)", id=f"{side}.mass=inf"),
            pytest.param((side, "mass"), -0.5, f"{side}.mass (=-0.5) must be >= 0",
                         id=f"{side}.mass<0"),
            pytest.param((side, "com"), [0.0, math.nan, 0.05], f"{side}.com (=",
                         id=f"{side}.com=nan"),
            pytest.param((side, "inertia"), [2e-3, 2e-3, math.inf, 0, 0, 0], f"{side}.inertia (=",
                         id=f"{side}.inertia=inf"),
            pytest.param((side, "inertia"), [2e-3, 2e-3, -1e-3, 0, 0, 0],
                         f"{side}.inertia (eigenvalues", id=f"{side}.inertia-not-psd"),
            pytest.param((side, "inertia"), [[2e-3, 1e-4, 0], [0, 2e-3, 0], [0, 0, 0.65e-3]],
                         f"{side}.inertia (=", id=f"{side}.inertia-asymmetric"),
            pytest.param((side, "inertia"), [1e-4, 1e-4, 1e-4, 0, 0, 0],
                         f"{side}.inertia: the tensor about the centre of mass",
                         id=f"{side}.inertia-too-small"),
            pytest.param((side, "inertia"), [2.25e-3, 2.25e-3, 3e-3, 0, 0, 0],
                         f"{side}.inertia: principal moments", id=f"{side}.inertia-triangle"),
            pytest.param((side, "inertia"), [1, 2], f"{side}.inertia", id=f"{side}.inertia-size"),
            # Unknown keys inside a part.
            pytest.param((side, "colour"), "red", "['colour']", id=f"{side}.unknown-key"),
        ]
    # Joint fields (the YAML shape is joint: {delta, friction, limits: {...}}).
    for name in ("delta", "friction"):
        cases.append(pytest.param(("joint", name), math.nan, f"joint.{name} (=nan)",
                                  id=f"joint.{name}=nan"))
    cases += [
        pytest.param(("joint", "friction"), -3.0, "joint.friction (=-3.0)", id="joint.friction<0"),
        pytest.param(("joint", "limits", "velocity"), 0.0, "joint.velocity_max (=0.0)",
                     id="joint.velocity=0"),
        pytest.param(("joint", "limits", "effort"), -1.0, "joint.effort_max (=-1.0)",
                     id="joint.effort<0"),
        pytest.param(("joint", "limits", "velocity"), math.inf, "joint.velocity_max (=inf)",
                     id="joint.velocity=inf"),
        pytest.param(("joint", "limits", "position"), [1.0, -1.0], "position_min (=1.0) must be <",
                     id="joint.position-reversed"),
        pytest.param(("joint", "limits", "position"), [0.0, math.nan], "joint.position_max (=nan)",
                     id="joint.position=nan"),
        pytest.param(("joint", "limits", "position"), [0.0], "joint.limits.position (=[0.0])",
                     id="joint.position-single"),
        # Unknown keys at every level.
        pytest.param(("joint", "stiffness"), 1.0, "unknown joint key(s) ['stiffness']",
                     id="joint.unknown-key"),
        pytest.param(("joint", "limits", "acceleration"), 1.0,
                     "unknown joint.limits key(s) ['acceleration']", id="joint.limits.unknown-key"),
        pytest.param(("colour",), "red", "unknown key(s) ['colour']", id="entry.unknown-key"),
        # Joint type.
        pytest.param(("joint_type",), "spherical", "joint_type (='spherical')", id="joint_type"),
    ]
    return cases


@pytest.mark.parametrize("path, value, expected", _yaml_cases())
def test_from_yaml_dict_names_module_and_field(path, value, expected):
    entry = _set(valid_entry(), path, value)
    with pytest.raises(ValidationError) as info:
        ModuleRecord.from_yaml_dict(UID, "b", entry)
    msg = str(info.value)
    assert msg.startswith(f"module {UID_HEX} (b): "), msg
    assert expected in msg
    # The prefix of the part or joint the field belongs to, when it has one.
    if path[0] in ("proximal", "distal", "joint") and len(path) > 1:
        assert f"{path[0]}." in msg or f"{path[0]} " in msg


def test_from_yaml_dict_missing_joint_type():
    entry = valid_entry()
    del entry["joint_type"]
    with pytest.raises(ValidationError, match=f"module {UID_HEX} \\(b\\): joint_type is missing"):
        ModuleRecord.from_yaml_dict(UID, "b", entry)


def test_from_yaml_dict_round_trip():
    rec = ModuleRecord.from_yaml_dict(UID, "b", valid_entry())
    assert ModuleRecord.from_yaml_dict(UID, "b", rec.to_yaml_dict()) == rec


# --------------------------------------------------------------------------- immutability, equality

def test_records_are_frozen():
    rec = _record()
    for obj, name, value in ((rec, "uid", 1), (rec, "type_name", "c"), (rec.proximal, "mass", 1.0),
                             (rec.proximal, "com", np.zeros(3)), (rec.joint, "friction", 0.0)):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, value)


def test_arrays_are_read_only_copies():
    com = np.array([0.0, 0.0, 0.05])
    inertia = np.diag([2.0e-3, 2.0e-3, 0.65e-3])
    part = PartParams(mass=0.5, com=com, inertia=inertia)
    for arr in (part.com, part.inertia):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 1.0
    # The record holds its own copies: changing the caller's arrays changes nothing.
    com[2] = 1.0
    inertia[0, 0] = 1.0
    assert part.com[2] == 0.05 and part.inertia[0, 0] == 2.0e-3


@pytest.mark.parametrize("seed", range(5), ids=lambda s: f"seed{s}")
def test_equality_and_hash(seed):
    rng = np.random.default_rng(seed)
    rec = random_module(rng)
    twin = ModuleRecord(uid=rec.uid, type_name=rec.type_name,
                        proximal=PartParams(**{f.name: getattr(rec.proximal, f.name)
                                               for f in dataclasses.fields(PartParams)}),
                        joint=dataclasses.replace(rec.joint),
                        distal=dataclasses.replace(rec.distal))
    assert twin == rec and hash(twin) == hash(rec)
    assert twin.proximal == rec.proximal and hash(twin.proximal) == hash(rec.proximal)
    assert len({rec, twin}) == 1
    # Any single changed field makes a different record.
    assert dataclasses.replace(rec, uid=rec.uid ^ 1) != rec
    assert dataclasses.replace(rec, distal=random_part(rng)) != rec
    assert dataclasses.replace(rec.proximal, a=rec.proximal.a + 1e-3) != rec.proximal
    assert dataclasses.replace(rec.joint, friction=rec.joint.friction + 1.0) != rec.joint
    com = np.array(rec.proximal.com)
    com[0] += 1e-9
    moved = PartParams(**{**{f.name: getattr(rec.proximal, f.name)
                             for f in dataclasses.fields(PartParams)}, "com": com,
                          "inertia": rec.proximal.inertia + steiner(rec.proximal.mass, com)
                          - steiner(rec.proximal.mass, rec.proximal.com)})
    assert moved != rec.proximal
    assert PartParams() != "not a part"


def test_equal_parts_hash_equal_with_negative_zero():
    a = PartParams()
    b = PartParams(com=[-0.0, 0.0, 0.0])
    assert a == b
    assert hash(a) == hash(b)


# --------------------------------------------------------------------------- library: Table III

# Giusti & Althoff 2015, Table III ("Information of the modules used for
# simulation"), SI units: per module (kinematics of proximal and distal part,
# delta_j, joint type), the parts' com (m), mass (kg), diagonal inertia
# (10^-3 kg m^2, about the connector origin) and FJ (N m s).
TABLE_III = {
    "a": dict(pl=dict(a=0.0, alpha=-math.pi / 2, p=-0.1, n=0.0, delta=0.0),
              dl=dict(a=0.0, alpha=-math.pi / 2, p=0.0, n=0.1, delta=0.0),
              delta_j=math.pi, joint_type="revolute",
              com_pl=[0, 0, 0.05], m_pl=0.5, i_pl=[2, 2, 0.65],
              com_dl=[0, 0, -0.05], m_dl=0.5, i_dl=[2, 2, 0.65], fj=3.0),
    "b": dict(pl=dict(a=0.0, alpha=0.0, p=-0.1, n=0.0, delta=0.0),
              dl=dict(a=0.0, alpha=0.0, p=-0.1, n=0.0, delta=0.0),
              delta_j=0.0, joint_type="revolute",
              com_pl=[0, 0, 0.05], m_pl=0.5, i_pl=[2, 2, 0.65],
              com_dl=[0, 0, -0.05], m_dl=0.5, i_dl=[2, 2, 0.65], fj=3.0),
    "c": dict(pl=dict(a=0.0, alpha=0.0, p=-0.1, n=0.0, delta=0.0),
              dl=dict(a=0.0, alpha=0.0, p=-0.05, n=0.0, delta=0.0),
              delta_j=0.0, joint_type="prismatic",
              com_pl=[0, 0, 0.05], m_pl=0.5, i_pl=[2, 2, 0.65],
              com_dl=[0, 0, -0.025], m_dl=0.25, i_dl=[0.36, 0.36, 0.31], fj=3.0),
}


@pytest.mark.parametrize("type_name", sorted(TABLE_III))
def test_paper_table3_matches_the_paper(type_name):
    library = load_library(TABLE3)
    assert sorted(library) == ["a", "b", "c"]
    rec = make_record(library, type_name, 5)
    ref = TABLE_III[type_name]
    for side, part in (("pl", rec.proximal), ("dl", rec.distal)):
        for name, value in ref[side].items():
            # The file writes pi/2 and pi to 17 digits, i.e. exactly the nearest double.
            assert getattr(part, name) == value, (side, name)
    assert rec.joint.delta == ref["delta_j"]
    assert rec.joint.joint_type is JointType(ref["joint_type"])
    assert rec.joint.friction == ref["fj"]
    for part, com, mass, diag in ((rec.proximal, ref["com_pl"], ref["m_pl"], ref["i_pl"]),
                                  (rec.distal, ref["com_dl"], ref["m_dl"], ref["i_dl"])):
        assert part.mass == mass
        np.testing.assert_array_equal(part.com, com)
        # 10^-3 · [..] multiplied here vs. 0.65e-3 parsed from the file: <= 1 ulp apart.
        np.testing.assert_allclose(part.inertia, 1e-3 * np.diag(diag), rtol=2 * EPS, atol=0)


# --------------------------------------------------------------------------- library: assemblies

def test_paper_babac_chain_and_uids():
    first, second = load_assembly(BABAC), load_assembly(BABAC)
    assert [m.type_name for m in first.modules] == ["b", "a", "b", "a", "c"]
    uids = [m.uid for m in first.modules]
    assert uids == [m.uid for m in second.modules], "derived uids must not change between loads"
    assert len(set(uids)) == 5
    # Derived ids have the top bit set so they never collide with small hand-given ids.
    assert all(2**63 <= u < 2**64 for u in uids)
    assert first == second
    np.testing.assert_array_equal(first.world2base, np.eye(4))
    np.testing.assert_array_equal(first.gravity, [0.0, 0.0, -9.81])
    library = load_library(TABLE3)
    for rec in first.modules:
        assert rec == make_record(library, rec.type_name, rec.uid)


def _write_assembly(tmp_path: Path, body: str, name: str = "arm.yaml") -> Path:
    path = tmp_path / name
    path.write_text(body, encoding="utf-8")
    return path


def test_explicit_uids_are_honoured(tmp_path):
    path = _write_assembly(tmp_path, f"""
library: {TABLE3}
chain: [{{type: b, uid: 0x10}}, a, {{type: c, uid: 0xFFFFFFFFFFFFFFFF}}, {{type: a}}]
""")
    asm = load_assembly(path)
    assert [m.type_name for m in asm.modules] == ["b", "a", "c", "a"]
    assert asm.modules[0].uid == 0x10
    assert asm.modules[2].uid == 2**64 - 1
    # A name alone and {type: a} without a uid both get a derived id, as in paper_babac.
    babac = load_assembly(BABAC)
    assert asm.modules[1].uid == babac.modules[1].uid
    assert asm.modules[3].uid == babac.modules[3].uid


def test_base_and_gravity_are_read(tmp_path):
    path = _write_assembly(tmp_path, f"""
library: {TABLE3}
chain: [b]
base: {{xyz: [0.1, 0.2, 0.3], rpy: [0.0, 0.0, 1.5707963267948966]}}
gravity: [0, 9.81, 0]
""")
    asm = load_assembly(path)
    np.testing.assert_allclose(asm.world2base[:3, 3], [0.1, 0.2, 0.3], rtol=0, atol=0)
    # Yaw of pi/2: x -> y, y -> -x (cos(pi/2) ~ 6e-17 in the zero entries).
    np.testing.assert_allclose(asm.world2base[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               rtol=0, atol=ROT_TOL)
    np.testing.assert_array_equal(asm.gravity, [0.0, 9.81, 0.0])


@pytest.mark.parametrize("body, expected", [
    # Library problems.
    pytest.param("library: missing.yaml\nchain: [b]\n", "does not exist", id="library-missing"),
    pytest.param("chain: [b]\n", "has no 'library:' entry", id="library-key-missing"),
    # Chain problems.
    pytest.param("library: {lib}\nchain: [b, z]\n",
                 "chain[1]: module type 'z' is not in the library", id="unknown-type"),
    pytest.param("library: {lib}\nchain: []\n", "'chain:' must be a non-empty list",
                 id="empty-chain"),
    pytest.param("library: {lib}\n", "give exactly one of 'chain:' (a serial arm) or 'modules:'", id="no-chain"),
    pytest.param("library: {lib}\nchain: b\n", "'chain:' must be a non-empty list",
                 id="chain-not-list"),
    pytest.param("library: {lib}\nchain: [b, 3]\n", "chain[1] (=3) must be a type name",
                 id="chain-entry-int"),
    pytest.param("library: {lib}\nchain: [{{type: b, colour: red}}]\n", "chain[0]",
                 id="chain-entry-extra-key"),
    pytest.param("library: {lib}\nchain: [{{type: b, uid: true}}]\n",
                 "chain[0] uid (=True) must be an integer", id="uid-bool"),
    pytest.param("library: {lib}\nchain: [{{type: b, uid: 7}}, {{type: a, uid: 7}}]\n",
                 "share uid 0x0000000000000007", id="duplicate-uid"),
    # Mounting problems.
    pytest.param("library: {lib}\nchain: [b]\nbase: {{xyz: [0, 0], rpy: [0, 0, 0]}}\n",
                 "xyz and rpy must be three numbers", id="base-short-xyz"),
    pytest.param("library: {lib}\nchain: [b]\nbase: {{xyz: [0, 0, 0], quat: [1, 0, 0, 0]}}\n",
                 "must be a mapping with keys xyz and rpy", id="base-unknown-key"),
    pytest.param("library: {lib}\nchain: [b]\nbase: [0, 0, 0]\n",
                 "must be a mapping with keys xyz and rpy", id="base-list"),
    pytest.param("library: {lib}\nchain: [b]\nbase: {{xyz: [0, .nan, 0]}}\n", "must be finite",
                 id="base-nan"),
    pytest.param("library: {lib}\nchain: [b]\ngravity: [0, -9.81]\n",
                 "gravity must be three finite numbers", id="gravity-short"),
    pytest.param("library: {lib}\nchain: [b]\ngravity: down\n", "gravity (='down')",
                 id="gravity-str"),
    # The file itself.
    pytest.param("library: {lib}\nchain: [b\n", "is not valid YAML", id="bad-yaml"),
    pytest.param("- b\n- a\n", "must be a mapping", id="not-a-mapping"),
    pytest.param("library: {lib}\nchain: [b]\nmount: floor\n", "unknown key(s) ['mount']",
                 id="unknown-key"),
])
def test_bad_assembly_files(tmp_path, body, expected):
    path = _write_assembly(tmp_path, body.format(lib=TABLE3))
    with pytest.raises(AssemblyError) as info:
        load_assembly(path)
    assert expected in str(info.value)
    assert isinstance(info.value, LookupError)


def test_missing_assembly_file(tmp_path):
    with pytest.raises(AssemblyError, match="does not exist"):
        load_assembly(tmp_path / "nope.yaml")


def test_bad_library_file(tmp_path):
    (tmp_path / "lib.yaml").write_text("types: {}\n", encoding="utf-8")
    path = _write_assembly(tmp_path, "library: lib.yaml\nchain: [b]\n")
    with pytest.raises(AssemblyError, match="must contain a 'modules:' mapping"):
        load_assembly(path)


@pytest.mark.parametrize("path, value, field", [
    pytest.param(("proximal", "mass"), -0.5, "proximal.mass", id="proximal.mass"),
    pytest.param(("distal", "inertia"), [2.25e-3, 2.25e-3, 3e-3, 0, 0, 0], "distal.inertia",
                 id="distal.inertia-triangle"),
    pytest.param(("joint", "friction"), -1.0, "joint.friction", id="joint.friction"),
    pytest.param(("joint", "limits", "effort"), 0.0, "joint.effort_max", id="joint.effort"),
])
def test_invalid_library_values_name_file_type_and_field(tmp_path, path, value, field):
    library = {"modules": {"good": valid_entry(), "bad": _set(valid_entry(), path, value)}}
    lib_path = tmp_path / "lib.yaml"
    lib_path.write_text(yaml.safe_dump(library), encoding="utf-8")
    asm_path = _write_assembly(tmp_path, "library: lib.yaml\nchain: [good]\n")
    for load in (lambda: load_library(lib_path), lambda: load_assembly(asm_path)):
        with pytest.raises(ValidationError) as info:
            load()
        msg = str(info.value)
        assert str(lib_path) in msg and "'bad'" in msg and field in msg, msg


# --------------------------------------------------------------------------- rpy

def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _reference_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z."""
    return _rz(yaw) @ _ry(pitch) @ _rx(roll)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


HALF_PI = math.pi / 2
RPY_EDGE = [
    # Zero and the single-axis right angles.
    (0.0, 0.0, 0.0), (HALF_PI, 0.0, 0.0), (0.0, 0.0, -HALF_PI), (math.pi, 0.0, 0.0),
    (0.0, 0.0, math.pi), (-HALF_PI, 0.3, HALF_PI),
    # Gimbal lock: pitch exactly ±π/2, with roll and yaw non-zero.
    (0.0, HALF_PI, 0.0), (0.0, -HALF_PI, 0.0), (0.4, HALF_PI, -0.7), (-1.2, -HALF_PI, 2.5),
    (math.pi, HALF_PI, math.pi),
    # Close to gimbal lock (cos pitch = 1e-6, 1e-9, 1e-12).
    (0.4, HALF_PI - 1e-6, -0.7), (0.4, HALF_PI - 1e-9, -0.7), (0.4, -HALF_PI + 1e-12, -0.7),
]


@pytest.mark.parametrize("rpy", RPY_EDGE + [tuple(np.random.default_rng(seed).uniform(
    [-math.pi, -HALF_PI, -math.pi], [math.pi, HALF_PI, math.pi])) for seed in range(20)],
    ids=[f"edge{i}" for i in range(len(RPY_EDGE))] + [f"seed{s}" for s in range(20)])
def test_rpy_matches_elementary_rotations_and_round_trips(rpy):
    mat = rpy_to_matrix(np.array(rpy))
    np.testing.assert_allclose(mat, _reference_rpy(*rpy), rtol=0, atol=ROT_TOL)
    back = matrix_to_rpy(mat)
    assert -HALF_PI <= back[1] <= HALF_PI
    # At or within 1e-10 of gimbal lock matrix_to_rpy folds yaw into roll, dropping
    # terms of size cos(pitch) <= 1e-10: the matrix comes back to ~2 cos(pitch).
    cos_pitch = abs(math.cos(rpy[1]))
    tol = ROT_TOL + (2.0 * cos_pitch if cos_pitch < 1e-10 else 0.0)
    np.testing.assert_allclose(_reference_rpy(*back), mat, rtol=0, atol=tol)
    if cos_pitch > 1e-4:
        # Away from the singularity the angles themselves are unique (mod 2π). The
        # sensitivity of roll/yaw is ~eps / cos(pitch).
        angle_tol = 10 * EPS / cos_pitch
        for got, want in zip(back, rpy):
            assert abs(_wrap(got - want)) < angle_tol, (back, rpy)
    else:
        # At lock only the pitch is unique; it must come out on the right side.
        assert math.copysign(1.0, back[1]) == math.copysign(1.0, rpy[1])
        assert abs(abs(back[1]) - HALF_PI) < 1e-5
