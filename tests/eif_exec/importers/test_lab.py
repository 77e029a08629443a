"""The lab's real task files: every one imports, and compiles or is rejected brick by brick."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.importers.lab import LabSource, dump_lab, export_lab, load_lab
from eif_exec.plan.dump import dump_plan
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.plan.stability import analyse_plan
from eif_exec.sources import load_file

COMPILES = {
    "AI": 10, "RI": 12, "bridge": 36, "chair": 17, "stack_1x1": 8, "stairs": 10,
    "stairs_rotated": 13, "tower": 5,
}  # fmt: skip
REJECTED = {
    # task: (bricks named in the errors, a phrase every error has)
    "bridge_top": (4, "floats when it is placed"),
    "stairs_top": (1, "floats when it is placed"),
    "wtts": (6, "overlaps"),
}
TASKS = sorted([*COMPILES, *REJECTED, "test"])


def task_path(datasets: Path, name: str) -> Path:
    return datasets / "lab-tasks" / "assembly_tasks" / f"{name}.json"


@pytest.mark.parametrize("name", TASKS)
def test_every_task_imports_and_round_trips_exactly(datasets: Path, name: str) -> None:
    path = task_path(datasets, name)
    rp = load_file(str(path))
    original = json.loads(path.read_text())
    assert export_lab(rp) == original
    assert json.loads(dump_lab(export_lab(rp))) == original
    # through the YAML plan as a person would keep it
    again = resolve(parse_plan(dump_plan(rp.plan), "roundtrip.yaml"))
    assert export_lab(again) == original


@pytest.mark.parametrize("name", sorted(COMPILES))
def test_feasible_tasks_compile(datasets: Path, name: str) -> None:
    program = compile_plan(load_file(str(task_path(datasets, name))))
    assert program.bricks == COMPILES[name]
    assert len({s.id for s in program.steps}) == len(program.steps)


@pytest.mark.parametrize("name", sorted(REJECTED))
def test_infeasible_tasks_name_each_brick_and_why(datasets: Path, name: str) -> None:
    count, phrase = REJECTED[name]
    path = task_path(datasets, name)
    with pytest.raises(PlanError) as info:
        compile_plan(load_file(str(path)))
    issues = info.value.issues
    assert len(issues) == count
    for issue in issues:
        assert issue.pos.file == str(path)
        assert issue.pos.line > 1
        assert issue.message.startswith("brick ")
        assert phrase in issue.message


def test_the_task_whose_bricks_float_until_bricks_above_are_added(datasets: Path) -> None:
    with pytest.raises(PlanError) as info:
        compile_plan(load_file(str(task_path(datasets, "test"))))
    messages = [i.message for i in info.value.issues]
    hanging = [m for m in messages if "only hangs from" in m]
    assert hanging, messages
    assert all("needs pressing up from below" in m for m in hanging)
    assert len(messages) == len(hanging) == 8  # its 1x1s and single-knob sites compile


def test_layers_from_zero_and_the_ground_and_existing_options(datasets: Path) -> None:
    test = load_file(str(task_path(datasets, "test")))
    assert min(b.layer for b in test.bricks) == 1  # z counted from 0
    top = str(task_path(datasets, "stairs_top"))
    grounded = load_file(top, ground=True)
    assert [b.layer for b in grounded.bricks] == [1, 2, 3, 4]
    assert compile_plan(grounded).bricks == 4
    assert export_lab(grounded) == json.loads(Path(top).read_text())
    bridge = str(task_path(datasets, "bridge"))
    continued = load_file(str(task_path(datasets, "bridge_top")), existing=[bridge])
    assert len(continued.existing) == 36
    with pytest.raises(PlanError, match="overlaps e"):
        compile_plan(continued)


def test_env_base_stands_bridge_top_on_the_pillars_its_env_places(datasets: Path) -> None:
    top = task_path(datasets, "bridge_top")
    rp = load_file(str(top), env_base=True)  # env_setup_bridge_top.json is found
    # the env's 2x4s b2_1..b2_14 stand under the corbels on the assemble plate: in place
    assert len(rp.existing) == 14
    assert {(b.type.name, b.rot, b.layer) for b in rp.existing} == {
        ("2x4", 90, z) for z in range(1, 8)
    }
    assert sorted({str((b.meta or {})["env"]) for b in rp.existing}) == sorted(
        f"b2_{k}" for k in range(1, 15)
    )
    assert rp.stock.slots is not None
    assert not {s.id for s in rp.stock.slots} & {f"b2_{k}" for k in range(1, 15)}
    assert [b.layer for b in rp.bricks] == [b["z"] for b in json.loads(top.read_text()).values()]
    assert export_lab(rp) == json.loads(top.read_text())
    rows = analyse_plan(rp)
    assert all(r.stable and r.error is None for r in rows)
    # on its pillars each corbel's second 1x4 is pressed two studs beyond the first one's
    # support and needs a hold, as the lab held it; on the plate (--ground) it goes straight
    # down through the first one
    held = [b.id for b in rp.bricks if (b.meta or {}).get("sup_robot_id")]
    assert [r.brick for r in rows if r.needs_support] == held
    grounded = analyse_plan(load_file(str(top), ground=True))
    assert {r.brick for r in rows if r.needs_support} - {
        r.brick for r in grounded if r.needs_support
    } == {"b2", "b7", "b12", "b17"}


def test_env_base_needs_the_env_on_the_assemble_plate(datasets: Path) -> None:
    stairs = str(task_path(datasets, "stairs"))
    with pytest.raises(PlanError, match="storage plate is not its assemble plate"):
        load_file(stairs, env=str(datasets / "lab-tasks" / "env_setup.json"), env_base=True)
    with pytest.raises(PlanError, match="no env_setup file"):
        load_lab(LabSource.read(stairs), env_base=True)
    # a task that starts on the plate stands on no env brick
    assert load_file(stairs, env_base=True).existing == []


def test_env_setup_gives_plates_and_stock(datasets: Path) -> None:
    rp = load_file(str(task_path(datasets, "tower")))  # env_setup_tower.json is found
    assert rp.board.studs == (48, 48)
    # the lab's plate pose is its centre: the board frame sits half a plate back
    assert rp.board.pose.x_mm == pytest.approx(408.1 - 192.0 * 0.99996, abs=5.0)
    assert rp.stock.slots is not None
    assert [b.stock for b in rp.bricks] == ["b2_1", "b2_6", "b2_2", "b2_7", "b2_3"]
    program = compile_plan(rp)
    assert [s.slot for s in program.steps if s.kind == "pick"] == [
        "b2_1", "b2_6", "b2_2", "b2_7", "b2_3"
    ]  # fmt: skip


def test_bad_task_files_are_errors_at_their_lines(tmp_path: Path) -> None:
    task = tmp_path / "bad.json"
    task.write_text(
        '{\n  "1": {"x": 0, "y": 0, "z": 1, "brick_id": 99, "ori": 0},\n'
        '  "2": {"x": 0, "y": "a", "z": 1, "brick_id": 2, "ori": 0},\n'
        '  "two": {"x": 0, "y": 0, "z": 1, "brick_id": 2, "ori": 3}\n}\n'
    )
    with pytest.raises(PlanError) as info:
        load_lab(LabSource.read(str(task)))
    assert [str(i).split(str(tmp_path) + "/")[1] for i in info.value.issues] == [
        "bad.json:2:45: step 1: unknown brick_id 99; known: 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12",
        "bad.json:3:3: step 2: non-integer y",
        "bad.json:4:3: step key 'two' is not a number",
    ]
    broken = tmp_path / "broken.json"
    broken.write_text('{"1": {"x": 0,, }}')
    with pytest.raises(PlanError, match=r"broken\.json:1:\d+: "):
        load_lab(LabSource.read(str(broken)))


APEX_STEP = (
    '"brick_id": 2, "ori": 0, "press_side": 1, "press_offset": 0, "manipulate_type": {m}, '
    '"attack_dir": -1, "press_x": {x}, "press_y": {y}, "press_z": {pz}, "press_ori": 0, '
    '"support_x": -1, "support_y": -1, "support_z": 0, "support_ori": -1, "brick_seq": {n}'
)


def test_apex_mr_fields_are_kept_and_a_brick_pressed_up_from_below_is_rejected(
    tmp_path: Path,
) -> None:
    steps = [(0, 0, 1, 0), (0, 2, 2, 0), (0, 4, 3, 0), (0, 6, 2, 1)]  # x, y, z, manipulate_type
    body = ",\n".join(
        f'  "{n}": {{"x": {x}, "y": {y}, "z": {z}, '
        + APEX_STEP.format(m=m, x=x, y=y, pz=z + 1 if m == 0 else z - 1, n=n)
        + "}"
        for n, (x, y, z, m) in enumerate(steps, start=1)
    )
    task = tmp_path / "apex.json"
    task.write_text("{\n" + body + "\n}\n")
    rp = load_file(str(task))
    assert export_lab(rp) == json.loads(task.read_text())
    with pytest.raises(PlanError) as info:
        compile_plan(rp)
    (issue,) = info.value.issues
    assert issue.pos.line == 5
    assert issue.message.startswith(
        f"brick b4 (2x4 at [0, 6, 2]): hangs from b3 ({task}:4) above it"
    )
    assert "pressing up from below" in issue.message


def test_stations_are_picked_from_again_and_again(tmp_path: Path) -> None:
    """A 258-brick task fed by two stations (the lab's ``b2_station1``): every brick comes
    from a station, where read as one brick each it was 'no usable stock slot left'."""
    cells = [(x, y) for y in range(0, 48, 4) for x in range(0, 48, 2)][:258]
    task = {
        str(n): {"x": x, "y": y, "z": 1, "brick_id": 2, "ori": 0, "brick_seq": n}
        for n, (x, y) in enumerate(cells, start=1)
    }
    (tmp_path / "big.json").write_text(json.dumps(task, indent=1))
    plate = {"x": 0.4, "y": 0.0, "z": 0.19, "roll": 0, "pitch": 0, "yaw": 0}
    env = {
        "assemble_plate": {**plate, "width": 48, "height": 48},
        "storage_plate": {**plate, "y": -0.3, "width": 32, "height": 32},
        "b2_station1": {"x": 0, "y": 0, "z": 1, "ori": 0},
        "b2_station2": {"x": 4, "y": 0, "z": 1, "ori": 0},
    }
    (tmp_path / "env_setup_big.json").write_text(json.dumps(env, indent=1))
    rp = load_file(str(tmp_path / "big.json"))
    assert rp.stock.slots == []
    assert [s.id for s in rp.stock.stations or []] == ["b2_station1", "b2_station2"]
    picks = [s.slot for s in compile_plan(rp).steps if s.kind == "pick"]
    assert len(picks) == 258
    assert set(picks) == {"b2_station1"}  # the first station of the type, every time


def test_an_error_names_the_file_of_an_existing_brick_it_points_at(datasets: Path) -> None:
    # `validate bridge_top.json --existing bridge.json`: the bricks it overlaps are in
    # bridge.json, so each reference says so (it said "(line 170)", naming no file)
    top, bridge = str(task_path(datasets, "bridge_top")), str(task_path(datasets, "bridge"))
    with pytest.raises(PlanError) as info:
        compile_plan(load_file(top, existing=[bridge]))
    issues = info.value.issues
    assert issues
    for issue in issues:
        assert issue.pos.file == top
        assert f"({bridge}:" in issue.message, issue.message
    first = issues[0].message
    line = int(first.rsplit(":", 1)[1].rstrip(")"))
    brick = first.split("overlaps ", 1)[1].split(" ", 1)[0]
    # the line named is the existing brick's step in bridge.json: e15 is its step "15"
    text = Path(bridge).read_text().splitlines()
    assert brick.startswith("e")
    assert text[line - 1].strip() == f'"{brick[1:]}":', text[line - 1]
