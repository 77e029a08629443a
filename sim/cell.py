"""The simulated cell: every peer around one world, on one event loop thread.

``SimCell`` starts the UR-protocol server (dashboard, primary, secondary, RTDE), the tool's Modbus
TCP server, the HTTP camera and (optionally) the tool's CANopen node on python-can's
virtual bus, all sharing one ``World``; ``cell_config()`` is the cell config that drives it
through the real drivers. ``eif-exec sim serve`` runs one in the foreground; ``eif-exec run
--sim`` and the tests run one in-process on ephemeral ports.
"""

from __future__ import annotations

import itertools
import logging
import math
from pathlib import Path
from types import TracebackType
from typing import Self

from drivers.asyncloop import LoopThread
from drivers.camera.config import HttpCameraConfig
from drivers.tool.config import CanopenToolConfig, ModbusToolConfig
from drivers.ur.config import UrArmConfig
from eif_exec.cell.config import CellConfig, PlateCalibration, SupportArmConfig
from eif_exec.core.geometry import STUD_PITCH_MM, Pose
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import load_plan_file
from sim.camera_server import CameraServer
from sim.config import SimConfig
from sim.eif_look import LOOKS
from sim.physics import PhysicsConfig
from sim.populate import apply_progress, world_from_plan
from sim.support_arm import SupportPusher
from sim.tool_modbus import ModbusToolServer
from sim.ur import UrServer
from sim.ur.pendant import PendantServer
from sim.world import Plate, World
from sim.world_view import Image, render_world

log = logging.getLogger(__name__)

DEFAULT_BOARD = Pose(x_mm=300.0)
DEFAULT_STOCK = Pose(y_mm=-300.0)
DEFAULT_STUDS = (32, 32)
SIM_CAMERA_TIMEOUT_S = 10.0
"""The simulated camera renders each frame on the CPU the executor and its perception share
(a real camera's frame is ready in milliseconds): on a busy machine a render can take
seconds, which is the machine, not a lost camera."""
DRIVER_LIVENESS_S = 1.0  # the UR driver's default liveness window (UrArmConfig.liveness_s)
WATCHDOG_WALL_S = 2.0
"""The watchdog period the cell config asks for by default (``SimConfig.watchdog_wall_s``),
in the client's (wall) seconds: the
controller counts it in its own seconds, ``time_scale`` times as many, since the client
feeds the watchdog at wall-clock rates. Far longer than a real cell's 0.1 s: the simulator
usually shares its process (and the GIL) with the client on a shared machine, where the
client's reader thread was seen starved for over 0.5 s, and that is no dead executor."""


def empty_world(physics: PhysicsConfig | None = None, seed: int = 0) -> World:
    """A board and a storage plate with nothing on them (a cell waiting for a job)."""
    plates = {
        "board": Plate("board", DEFAULT_STUDS, DEFAULT_BOARD, DEFAULT_BOARD),
        "stock": Plate("stock", DEFAULT_STUDS, DEFAULT_STOCK, DEFAULT_STOCK),
    }
    return World(plates=plates, physics=physics or PhysicsConfig(), seed=seed)


def world_for(config: SimConfig, plan: ResolvedPlan | None = None) -> World:
    """The world ``config`` describes: ``plan`` (or the config's plan file) staged in it."""
    if plan is None and config.plan is not None:
        plan = resolve(load_plan_file(config.plan))
    if plan is None:
        world = empty_world(config.physics, config.seed)
    else:
        world = world_from_plan(
            plan,
            calibration_error_mm=config.calibration_error_mm,
            error_direction_deg=config.error_direction_deg,
            calibration_z_mm=config.calibration_z_mm,
            calibration_yaw_deg=config.calibration_yaw_deg,
            physics=config.physics,
            seed=config.seed,
        )
    if config.look != "default":
        world.look = LOOKS[config.look]
    return world


def support_poses(config: SimConfig, world: World) -> tuple[Pose, Pose]:
    """The simulated support arm's base (main arm's frame) and park (its own frame): the
    config's, or beyond the middle of the board's +y edge (``SimSupportArm``)."""
    plate = world.plates["board"]
    b, (sx, sy) = plate.nominal, plate.studs
    w, h = sx * STUD_PITCH_MM, sy * STUD_PITCH_MM
    c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))

    def on_board(x: float, y: float, z: float) -> tuple[float, float, float]:
        return (b.x_mm + c * x - s * y, b.y_mm + s * x + c * y, b.z_mm + z)

    given = config.support_arm
    bx, by, bz = on_board(w / 2, h + 300.0, -100.0)
    base = given.base or Pose(x_mm=bx, y_mm=by, z_mm=bz, yaw_deg=b.yaw_deg - 90.0)
    if given.park is not None:
        return base, given.park
    px, py, pz = on_board(w / 2, h + 60.0, 3.0)
    cb, sb = math.cos(math.radians(base.yaw_deg)), math.sin(math.radians(base.yaw_deg))
    dx, dy = px - base.x_mm, py - base.y_mm
    park = Pose(x_mm=cb * dx + sb * dy, y_mm=-sb * dx + cb * dy, z_mm=pz - base.z_mm,
                roll_deg=180.0)  # fmt: skip
    return base, park


class SimCell:
    """The simulated cell's peers; ``start()`` returns the bound ports."""

    def __init__(self, config: SimConfig | None = None, world: World | None = None) -> None:
        self.config = config or SimConfig()
        self.world = world if world is not None else world_for(self.config)
        self.ports: dict[str, int] = {}
        self._loop: LoopThread | None = None
        self._seq = itertools.count(1)
        cfg = self.config
        self.ur = UrServer(
            self.world,
            time_scale=cfg.time_scale,
            rtde_frequency_hz=cfg.rtde_frequency_hz,
            force_limit_n=cfg.force_limit_n,
            programs_dir=Path(cfg.programs_dir) if cfg.programs_dir is not None else None,
        )
        self.pendant = PendantServer(self.ur)
        self.support: UrServer | None = None
        """The support arm's controller (``SimConfig.support_arm``), moving its pusher."""
        self.pusher: SupportPusher | None = None
        if cfg.support_arm.enabled:
            self.support_base, self.support_park = support_poses(cfg, self.world)
            self.pusher = SupportPusher(self.world, self.support_base, self.support_park)
            self.support = UrServer(
                self.pusher,
                time_scale=cfg.time_scale,
                rtde_frequency_hz=cfg.rtde_frequency_hz,
                force_limit_n=cfg.force_limit_n,
            )
        self.modbus = ModbusToolServer(self.world)
        self.camera = CameraServer(
            self.render, jpeg_quality=cfg.jpeg_quality, mjpeg_fps=cfg.mjpeg_fps
        )
        self.canopen = None
        if cfg.canopen.enabled:
            from sim.tool_canopen import CanopenToolNode

            self.canopen = CanopenToolNode(
                self.world, channel=cfg.canopen.channel, node_id=cfg.canopen.node_id
            )

    def stage(self, plan: ResolvedPlan, done: set[str] | None = None) -> None:
        """Set the world up for ``plan``: a fresh board with its existing structure and its
        bricks in the stock, with this cell's calibration error (for each job the service
        runs on a simulated cell); with ``done`` (step ids of a resumed job) moved on to
        where those steps left it. The plates stay where this cell has them (their nominal
        poses are the calibration ``cell_config`` reports, which the service compiles every
        plan against), whatever pose the plan gives its board and stock."""
        cfg = self.config
        fresh = world_from_plan(
            plan,
            calibration_error_mm=cfg.calibration_error_mm,
            error_direction_deg=cfg.error_direction_deg,
            calibration_z_mm=cfg.calibration_z_mm,
            calibration_yaw_deg=cfg.calibration_yaw_deg,
            board_pose=self.world.plates["board"].nominal,
            stock_pose=self.world.plates["stock"].nominal,
            physics=cfg.physics,
            seed=cfg.seed,
        )
        self.world.restage(fresh.plates, fresh.bricks, fresh.seed, fresh.stations)
        if done:
            apply_progress(self.world, plan, done)

    def render(self) -> Image:
        """The EiF camera's frame now (called by the HTTP camera, off the event loop)."""
        return render_world(self.world, self.config.camera, next(self._seq))

    def start(self) -> dict[str, int]:
        """Start every peer; the ports they bound (0 in the config = ephemeral)."""
        if self._loop is not None:
            return self.ports
        cfg, ports = self.config, self.config.ports
        self._loop = LoopThread("sim-cell")
        try:
            ur = self._loop.run(
                self.ur.start(
                    cfg.host,
                    ports.dashboard,
                    ports.secondary,
                    ports.rtde,
                    ports.realtime,
                    ports.primary,
                )
            )
            pendant = self._loop.run(self.pendant.start(cfg.host, ports.pendant))
            support: dict[str, int] = {}
            if self.support is not None:
                sp = cfg.support_arm.ports
                support = self._loop.run(
                    self.support.start(
                        self.support_host, sp.dashboard, sp.secondary, sp.rtde, sp.realtime,
                        sp.primary,
                    )
                )  # fmt: skip
            modbus = self._loop.run(self.modbus.start(cfg.host, ports.modbus))
            camera = self._loop.run(self.camera.start(cfg.host, ports.camera_http))
            if self.canopen is not None:
                self.canopen.start()
        except BaseException:
            self.stop()
            raise
        self.ports = {**ur, "modbus": modbus, "camera_http": camera, "pendant": pendant}
        self.ports.update({f"support_{name}": port for name, port in support.items()})
        return self.ports

    def stop(self) -> None:
        """Stop every peer and the loop; nothing is left running. Idempotent."""
        loop, self._loop = self._loop, None
        if loop is None:
            return
        try:
            if self.canopen is not None:
                self.canopen.stop()
            servers = (self.camera, self.modbus, self.pendant, self.support, self.ur)
            for server in [s for s in servers if s is not None]:
                try:
                    loop.run(server.stop())
                except Exception:  # stop the others whatever one does
                    log.exception("stopping %s", type(server).__name__)
        finally:
            loop.close()

    @property
    def time_scale(self) -> float:
        """How much faster than real time the simulated controllers run."""
        return self.config.time_scale

    def cell_config(self, tool: str | None = None) -> CellConfig:
        """The cell config that drives this cell through the real drivers."""
        if not self.ports:
            raise RuntimeError("start the simulated cell first")
        cfg, host = self.config, self.config.host
        kind = tool or cfg.tool
        arm = self._arm_config("")
        tool_config: ModbusToolConfig | CanopenToolConfig
        if kind == "canopen":
            tool_config = CanopenToolConfig(
                type="canopen", channel=cfg.canopen.channel, node_id=cfg.canopen.node_id
            )
        else:
            tool_config = ModbusToolConfig(type="modbus", host=host, port=self.ports["modbus"])
        return CellConfig(
            name="simulated cell",
            arm=arm,
            tool=tool_config,
            camera=HttpCameraConfig(
                type="http",
                url=f"http://{host}:{self.ports['camera_http']}/snapshot.jpg",
                timeout_s=SIM_CAMERA_TIMEOUT_S,
            ),
            board=PlateCalibration(pose=self.world.plates["board"].nominal),
            stock=PlateCalibration(pose=self.world.plates["stock"].nominal),
            perception=cfg.camera,
            support_arm=None
            if self.support is None
            else SupportArmConfig(
                arm=self._arm_config("support_"),
                base=self.support_base,
                park=self.support_park,
                # silent for a watchdog period mid-hold: a fault; lowered by its controller
                # a watchdog period after its own lapsed (both in the client's wall seconds)
                silence_s=cfg.watchdog_wall_s,
                retract_after_s=cfg.watchdog_wall_s * cfg.time_scale,
            ),
        )

    @property
    def support_host(self) -> str:
        """The address the support arm's controller binds (``SimSupportArm.host``)."""
        return self.config.support_arm.host or self.config.host

    def _arm_config(self, prefix: str) -> UrArmConfig:
        """The driver's config of the main arm's controller (``prefix`` ``""``) or the
        support arm's (``support_``)."""
        cfg = self.config
        return UrArmConfig(
            type="ur",
            host=self.support_host if prefix else cfg.host,
            dashboard_port=self.ports[f"{prefix}dashboard"],
            primary_port=self.ports[f"{prefix}primary"],
            rtde_port=self.ports[f"{prefix}rtde"],
            watchdog_s=cfg.watchdog_wall_s * cfg.time_scale,
            # wall seconds without a heartbeat: as long as the watchdog, and at least the
            # driver's default
            liveness_s=max(cfg.watchdog_wall_s, DRIVER_LIVENESS_S),
        )

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
