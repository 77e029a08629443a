"""The service's settings: ``EIF_*`` environment variables over an optional YAML file.

Priority, highest first: the values given to ``load_settings`` (the command line), the
environment (``EIF_PORT=8080``; ``EIF_API_KEYS=key1,key2`` comma-separated), the config
file (``--config FILE``: YAML with the same names, lower case), the defaults.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, HttpUrl, ValidationError, field_validator
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from api.origin import ANY_HOST, parse_origin, split_host
from eif_exec.core.errors import ConfigError, SourceIssue, SourcePos
from eif_exec.core.loading import read_text, translate_errors
from eif_exec.core.source import SourceMap
from eif_exec.core.yamlsrc import parse_yaml

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
DEFAULT_MAX_BODY = 2 * 1024 * 1024


Role = Literal["viewer", "operator", "admin"]
"""What a key may do: read (viewer); run jobs and the cell (operator); also read the audit
log and the notification deliveries (admin). Each role may do what the one before may."""
ROLES: tuple[Role, ...] = ("viewer", "operator", "admin")
Topic = Literal["job_state", "defect", "refill"]
"""What a notification is about: a job's state changed, a defect was found, a job paused
for a stock slot to be refilled."""
TOPICS: tuple[Topic, ...] = ("job_state", "defect", "refill")


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ApiKey(_Entry):
    """A key of ``api_keys``: ``X-API-Key: <key>`` acts as ``name`` with ``role``."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")]
    key: Annotated[str, Field(min_length=1, max_length=512)]
    role: Role = "operator"

    @field_validator("key")
    @classmethod
    def _not_blank(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("an API key may not be blank")
        return value


def bare_key(key: str) -> ApiKey:
    """A key given without a name (``EIF_API_KEYS=k1,k2``): an operator's, named by the
    first 8 hex digits of its SHA-256 (the audit log names it so, never the key)."""
    digest = hashlib.sha256(key.encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return ApiKey(name=f"operator-{digest}", key=key, role="operator")


class Webhook(_Entry):
    """A webhook: a JSON POST to ``url`` for each event of ``events`` (all if not given),
    signed with ``secret`` (``X-EIF-Signature: sha256=<hex HMAC-SHA256 of the body>``)."""

    url: HttpUrl
    events: list[Topic] | None = Field(default=None, min_length=1)
    secret: Annotated[str, Field(min_length=1, max_length=512)] | None = None


def apprise_plugin(url: str) -> Any:
    """Apprise's notifier for ``url`` (``None``: Apprise has none for it). Apprise is
    imported here, on first use (0.7 s: only where notifications are set); its plugins'
    loading warns of the ``imghdr`` it imports on Python 3.11 (a shim from 3.13), silenced."""
    import apprise

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "'imghdr' is deprecated", DeprecationWarning)
        return apprise.Apprise.instantiate(url)


class NotifyTarget(_Entry):
    """A service reached through Apprise (``mailto://``, ``slack://``, ``ntfy://``,
    ``json://`` ...: its URL, https://github.com/caronc/apprise/wiki) for ``events``."""

    url: Annotated[str, Field(min_length=3, max_length=2000)]
    events: list[Topic] | None = Field(default=None, min_length=1)

    @field_validator("url")
    @classmethod
    def _known(cls, value: str) -> str:
        if apprise_plugin(value.strip()) is None:
            scheme = value.split("://", 1)[0] if "://" in value else value[:20]
            raise ValueError(f"Apprise cannot use this URL (scheme {scheme!r})")
        return value.strip()


class Settings(BaseSettings):
    """Everything ``create_app`` needs to know (see the module docstring for the sources)."""

    model_config = SettingsConfigDict(env_prefix="EIF_", extra="forbid", frozen=True)

    host: str = Field(default=DEFAULT_HOST, description="address to bind (loopback unless keys)")
    port: Annotated[int, Field(ge=0, le=65535)] = DEFAULT_PORT
    data_dir: Path = Field(default=Path("eif-data"), description="store and recordings")
    sim: bool = Field(
        default=False,
        description="drive the simulated cell (in the worker process; one_process: in this one)",
    )
    cell_config: Path | None = Field(default=None, description="cell config YAML (not --sim)")
    store: str | None = Field(
        default=None,
        description="the job store: postgresql://... (shared by workers and API processes) or "
        "an SQLite file (default: eif.sqlite under data_dir); with neither sim nor "
        "cell_config the service is an API of the workers on a PostgreSQL store",
    )
    api_keys: Annotated[list[ApiKey], NoDecode] = Field(
        default_factory=list,
        description="keys accepted in X-API-Key: `{name, key, role}` (roles viewer, operator, "
        "admin); a bare key (EIF_API_KEYS=k1,k2) is an operator's",
    )
    protect_reads: bool = Field(
        default=False,
        description="with api_keys, every read (jobs, camera, recordings, defects, events, "
        "metrics...) needs a key too, a viewer's at least (else only state changes do)",
    )
    webhooks: list[Webhook] = Field(
        default_factory=list, description="`{url, events, secret}`: JSON POSTs of job events"
    )
    notify: Annotated[list[NotifyTarget], NoDecode] = Field(
        default_factory=list,
        description="Apprise URLs (mail, chat, push) told of job events, or `{url, events}` "
        "(EIF_NOTIFY: comma-separated URLs)",
    )
    notify_attempts: Annotated[int, Field(ge=1, le=20)] = Field(
        default=6, description="tries of each webhook or notify delivery before it is failed"
    )
    notify_retry_s: Annotated[float, Field(gt=0, le=600)] = Field(
        default=2.0,
        description="the wait after a delivery's first failed try, doubled after each, at "
        "most notify_max_delay_s",
    )
    notify_max_delay_s: Annotated[float, Field(gt=0, le=3600)] = 120.0
    notify_timeout_s: Annotated[float, Field(gt=0, le=120)] = Field(
        default=10.0, description="one webhook POST's connect and read timeout"
    )
    retention_days: Annotated[float, Field(gt=0, le=100_000)] | None = Field(
        default=None,
        description="finished jobs (with their recordings and videos) are deleted this long "
        "after they finished; audit entries and deliveries too (none: kept)",
    )
    retention_bytes: Annotated[int, Field(ge=0)] | None = Field(
        default=None,
        description="while the finished jobs' files under data_dir take more than this, the "
        "longest finished job is deleted (none: no bound)",
    )
    retention_every_s: Annotated[float, Field(ge=1, le=86_400 * 7)] = Field(
        default=3600.0, description="how often the retention runs (and once at start)"
    )
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Host values served besides the bind address and the loopback names "
        "(`name`: without a port or with the bound one; `name:port`; `*`: any host)",
    )
    allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="origins (`http(s)://host[:port]`) besides the service's own that may "
        "send POST, PUT, PATCH and DELETE from a browser",
    )
    max_body_bytes: Annotated[int, Field(ge=1024, le=256 * 1024 * 1024)] = DEFAULT_MAX_BODY
    max_bricks: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        default=10_000,
        description="the most bricks a submitted plan may expand to (repeats multiplied, "
        "includes counted), refused before it is expanded (the lab's largest task has 258)",
    )
    max_plan_cpu_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        default=1.5,
        description="the CPU time checking one submitted plan may take (loading, compiling "
        "and, for /plans/validate, its estimate and reach, together): past it a 422 naming "
        "this setting, so that any plan is answered within 2 s (parsing and the answer "
        "besides) on an idle machine; the work also stops when the client goes",
    )
    max_queued_jobs: Annotated[int, Field(ge=1, le=100_000)] = Field(
        default=100, description="jobs that may wait in the queue; a submit past it is a 429"
    )
    min_free_disk_mb: Annotated[int, Field(ge=0, le=10**9)] = Field(
        default=500,
        description="new jobs are refused (507) while the data folder's disk (the SQLite store "
        "and the recordings) has less free space than this",
    )
    max_event_streams: Annotated[int, Field(ge=1, le=100_000)] = Field(
        default=200, description="open SSE streams (GET /jobs/{id}/events) in all; 503 past it"
    )
    max_camera_streams: Annotated[int, Field(ge=1, le=100_000)] = Field(
        default=20,
        description="open MJPEG streams (GET /cell/camera.mjpg) in all; 503 past it (each "
        "frame is made once for all of them, but each viewer is sent its own copy, about "
        "140 KB/s at 4 frames/s: a lab's screens, not an audience)",
    )
    header_timeout_s: Annotated[float, Field(ge=0.1, le=600)] = Field(
        default=10.0, description="a request's headers must arrive within this (else 408, closed)"
    )
    body_timeout_s: Annotated[float, Field(ge=0.1, le=3600)] = Field(
        default=30.0, description="a request's body must arrive within this of its headers"
    )
    max_connections_per_address: Annotated[int, Field(ge=1, le=100_000)] = Field(
        default=100, description="open connections (streams included) from one address; 503 past"
    )
    max_connections: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        default=1000,
        description="open connections in all (kept below the descriptor limit); 503 past it",
    )
    plan_library: Path | None = Field(
        default=None,
        description="folder of plans that submitted plans may `include` (read once at start-up;"
        " includes name files in it, never a path on disk)",
    )
    sim_time_scale: Annotated[float, Field(gt=0, le=1000)] = 25.0
    sim_calibration_error_mm: Annotated[float, Field(ge=0, le=20)] = 0.0
    sim_calibration_yaw_deg: Annotated[float, Field(ge=-10, le=10)] = 0.0
    sim_seed: int = 0
    sse_heartbeat_s: Annotated[float, Field(gt=0, le=300)] = 15.0
    mjpeg_fps: Annotated[float, Field(gt=0, le=30)] = 4.0
    record: bool = Field(default=True, description="record every job as MCAP")
    one_process: bool = Field(
        default=False,
        description="run the cell (executor, perception, the simulator) in the API's process "
        "instead of a worker process of its own (tests that reach into the simulator; the "
        "API then competes with the executor for the GIL)",
    )

    api_nice: Annotated[int, Field(ge=0, le=19)] = Field(
        default=0,
        description="how much lower than its worker process's the API process runs its CPU "
        "priority (nice, added to the one it was started at) once it has started the worker: "
        "on contended cores the requests wait for the job (measured: no pace gained under a "
        "slowloris, another address's answers 10 times slower; docs/security.md); 0: the same",
    )
    worker_restarts: Annotated[int, Field(ge=0, le=100)] = Field(
        default=5,
        description="how many times in ten minutes the API starts its worker process again "
        "after it died (0: never; the cell's routes then answer 503 until a restart)",
    )

    @field_validator("allowed_hosts", "allowed_origins", mode="before")
    @classmethod
    def _split_list(cls, value: Any) -> Any:
        """A comma-separated string (an environment variable) as a list."""
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    @field_validator("api_keys", mode="before")
    @classmethod
    def _bare_keys(cls, value: Any) -> Any:
        """A key given as a string is an operator's (``bare_key``); a string of them is
        comma-separated (an environment variable)."""
        if isinstance(value, str):
            value = [k.strip() for k in value.split(",") if k.strip()]
        if isinstance(value, list):
            out: list[Any] = []
            for k in value:
                if isinstance(k, str):
                    if not k.strip():
                        raise ValueError("an API key may not be blank")
                    out.append(bare_key(k.strip()))
                else:
                    out.append(k)
            return out
        return value

    @field_validator("api_keys")
    @classmethod
    def _keys_unique(cls, value: list[ApiKey]) -> list[ApiKey]:
        names = [k.name for k in value]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"API key names must differ: {', '.join(twice)} given twice")
        keys = [k.key for k in value]
        if len(set(keys)) != len(keys):
            raise ValueError("the same key is given twice (each key has one name and role)")
        return value

    @field_validator("notify", mode="before")
    @classmethod
    def _bare_urls(cls, value: Any) -> Any:
        """An Apprise URL given as a string is for every event."""
        if isinstance(value, str):
            value = [u.strip() for u in value.split(",") if u.strip()]
        if isinstance(value, list):
            return [{"url": u} if isinstance(u, str) else u for u in value]
        return value

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts(cls, value: list[str]) -> list[str]:
        for entry in value:
            if entry.strip() != ANY_HOST:
                split_host(entry)  # ValueError: pydantic's error at the setting
        return value

    @field_validator("allowed_origins")
    @classmethod
    def _origins(cls, value: list[str]) -> list[str]:
        for entry in value:
            parse_origin(entry)
        return value


def read_config_file(path: str | Path) -> tuple[dict[str, Any], SourceMap]:
    """The mapping a YAML settings file holds and where its parts are (``ConfigError`` with
    a position if the file cannot be read or is not a mapping)."""
    name = str(path)
    data, source = parse_yaml(read_text(name), name)
    if data is None:
        return {}, source
    if not isinstance(data, dict):
        raise ConfigError.at(name, 1, 1, "a settings file holds a mapping of settings")
    return data, source


def load_settings(config_file: str | Path | None = None, **overrides: Any) -> Settings:
    """Settings from ``overrides`` (``None`` values ignored), the environment and the file.

    A value that fails validation is a ``ConfigError`` at its place: the file's line and
    column, or the environment variable or command-line option that gave it.
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    file_values, source = ({}, None) if config_file is None else read_config_file(config_file)

    class _WithFile(Settings):
        @classmethod
        def settings_customise_sources(
            cls,
            settings_cls: type[BaseSettings],
            init_settings: PydanticBaseSettingsSource,
            env_settings: PydanticBaseSettingsSource,
            dotenv_settings: PydanticBaseSettingsSource,
            file_secret_settings: PydanticBaseSettingsSource,
        ) -> tuple[PydanticBaseSettingsSource, ...]:
            return init_settings, env_settings, InitSettingsSource(settings_cls, file_values)

    try:
        if source is None:
            return Settings(**given)
        return Settings.model_validate(_WithFile(**given).model_dump())
    except ValidationError as exc:
        raise ConfigError(_issues(exc, given, file_values, source)) from None


def _issues(
    exc: ValidationError,
    given: dict[str, Any],
    file_values: dict[str, Any],
    source: SourceMap | None,
) -> list[SourceIssue]:
    """Each error at the place its value came from (the highest-priority source giving it)."""
    issues: list[SourceIssue] = []
    from_file = []
    for err in exc.errors():
        name = str(err["loc"][0]) if err["loc"] else ""
        env = f"{Settings.model_config.get('env_prefix', '')}{name}".upper()
        if name in given:
            where, label = "<command line>", f"--{name.replace('_', '-')}"
        elif any(k.upper() == env for k in os.environ):
            where, label = "<environment>", env
        elif source is not None and (name in file_values or err["type"] == "extra_forbidden"):
            from_file.append(err)
            continue
        else:
            where, label = "<settings>", name
        message = str(err["msg"])
        issues.append(
            SourceIssue(SourcePos(where, 1, 1), f"{label}: {message}, got {err.get('input')!r}")
        )
    if from_file and source is not None:
        issues += translate_errors(from_file, file_values, source, Settings)
    return issues
