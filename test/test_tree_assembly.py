"""Tree assemblies: multi-output records, parent connectors and tree assembly files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import AssemblyError, ValidationError
from modrobot_ros.library import assembly_to_yaml, load_assembly, load_library, make_record
from modrobot_ros.records import OUTPUTS_MAX, ModuleRecord, PartParams

CONFIG = Path(__file__).resolve().parents[1] / "config"
TABLE3 = CONFIG / "modules" / "paper_table3.yaml"
KIT = CONFIG / "modules" / "branching_kit.yaml"
TWO_ARMS = CONFIG / "assemblies" / "two_arm_torso.yaml"


def _write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "tree.yaml"
    path.write_text(body.format(lib=TABLE3, kit=KIT))
    return path


def test_multi_output_record_yaml_round_trip() -> None:
    torso = make_record(load_library(KIT), "t", 7)
    assert torso.n_outputs == 2
    assert torso.outputs[0] is torso.distal
    assert torso.outputs[1].alpha == pytest.approx(1.5707963267948966)
    again = ModuleRecord.from_yaml_dict(7, "t", torso.to_yaml_dict())
    assert again == torso
    assert isinstance(torso.to_yaml_dict()["distal"], list)


def test_single_output_yaml_stays_a_mapping() -> None:
    b = make_record(load_library(TABLE3), "b", 1)
    assert b.n_outputs == 1 and b.extra_outputs == ()
    assert isinstance(b.to_yaml_dict()["distal"], dict)


@pytest.mark.parametrize("extra, match", [
    ((PartParams(),) * OUTPUTS_MAX, f"at most {OUTPUTS_MAX}"),
    (("not a part",), "output connector 1 must be a PartParams"),
    (3, "extra_outputs must be a sequence"),
])
def test_bad_extra_outputs_are_refused(extra, match) -> None:
    b = make_record(load_library(TABLE3), "b", 1)
    with pytest.raises(ValidationError, match=match):
        ModuleRecord(uid=1, type_name="b", proximal=b.proximal, joint=b.joint, distal=b.distal,
                     extra_outputs=extra)


def test_bad_distal_list_names_the_connector() -> None:
    entry = load_library(KIT)["t"]
    bad = dict(entry, distal=[entry["distal"][0], {"mass": -1.0}])
    with pytest.raises(ValidationError, match=r"distal\[1\]\.mass"):
        ModuleRecord.from_yaml_dict(1, "t", bad)
    with pytest.raises(ValidationError, match="empty list"):
        ModuleRecord.from_yaml_dict(1, "t", dict(entry, distal=[]))


def test_two_arm_torso_file() -> None:
    asm = load_assembly(TWO_ARMS)
    assert asm.parents == (-1, 0, 1, 2, 0, 4, 5)
    assert asm.parent_connectors == (0, 0, 0, 0, 1, 0, 0)
    assert asm.leaves == (3, 6)
    assert asm.children(0) == [(0, 1), (1, 4)]
    assert not asm.is_chain
    assert [m.type_name for m in asm.modules] == ["t", "a", "b", "c", "a", "b", "c"]


def test_chain_files_are_chains() -> None:
    asm = load_assembly(CONFIG / "assemblies" / "paper_babac.yaml")
    assert asm.is_chain and asm.leaves == (4,)
    assert asm.parent_connectors == (0,) * 5


def test_parent_by_index_and_default_previous(tmp_path: Path) -> None:
    path = _write(tmp_path, "library: [{lib}, {kit}]\nmodules:\n"
                            "  - t\n  - {{type: b, parent: 0, connector: 1}}\n  - a\n"
                            "  - {{type: c, parent: 0}}\n")
    asm = load_assembly(path)
    assert asm.parents == (-1, 0, 1, 0)
    assert asm.parent_connectors == (0, 1, 0, 0)


def test_yaml_round_trip_of_a_tree(tmp_path: Path) -> None:
    asm = load_assembly(TWO_ARMS)
    path = tmp_path / "copy.yaml"
    path.write_text(yaml.safe_dump(assembly_to_yaml(asm)))
    again = load_assembly(path)
    assert again == asm


@pytest.mark.parametrize("body, expected", [
    pytest.param("library: [{lib}, {kit}]\nmodules:\n  - t\n  - {{type: b, parent: 0, connector: 2}}\n",
                 "which has connectors 0..1", id="connector-out-of-range"),
    pytest.param("library: [{lib}, {kit}]\nmodules:\n  - t\n  - {{type: b, parent: 0}}\n"
                 "  - {{type: b, parent: 0}}\n", "a connector takes one module", id="connector-taken"),
    pytest.param("library: {lib}\nmodules:\n  - b\n  - {{type: b, parent: left}}\n",
                 "parent 'left' is not the name of an earlier entry", id="unknown-parent"),
    pytest.param("library: {lib}\nmodules:\n  - b\n  - {{type: b, parent: 1}}\n",
                 "parent index 1 must name an earlier entry", id="parent-not-earlier"),
    pytest.param("library: {lib}\nmodules:\n  - {{type: b, name: x}}\n  - {{type: b, name: x}}\n",
                 "name 'x' is already used", id="duplicate-name"),
    pytest.param("library: {lib}\nmodules:\n  - b\n  - {{type: b, parent: base}}\n",
                 "exactly one module must sit on the base", id="two-on-base"),
    pytest.param("library: {lib}\nmodules:\n  - b\n  - {{type: b, connector: -1}}\n",
                 "connector (=-1) must be an integer >= 0", id="negative-connector"),
    pytest.param("library: {lib}\nmodules:\n  - {{type: b, joint: 3}}\n",
                 "must be a type name or a mapping with keys", id="unknown-entry-key"),
    pytest.param("library: {lib}\nchain: [b]\nmodules: [b]\n", "give exactly one of", id="both"),
    pytest.param("library: [{lib}, {lib}]\nchain: [b]\n", "is defined in both", id="type-twice"),
    pytest.param("library: 3\nchain: [b]\n", "must be a path, a list of paths", id="library-int"),
    pytest.param("library: {{modules: {{b: {{joint_type: hinge}}}}}}\nchain: [b]\n",
                 "joint_type", id="inline-library-bad-entry"),
])
def test_bad_tree_files(tmp_path: Path, body: str, expected: str) -> None:
    path = _write(tmp_path, body)
    with pytest.raises((AssemblyError, ValidationError)) as info:
        load_assembly(path)
    assert expected in str(info.value)


def test_base_module_must_use_connector_zero() -> None:
    b = make_record(load_library(TABLE3), "b", 1)
    with pytest.raises(AssemblyError, match="parent connector must be 0"):
        Assembly.tree([b], [-1], [1])
