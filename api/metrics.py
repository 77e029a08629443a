"""``/metrics``: Prometheus text exposition, one registry per app (no global state).

- ``eif_jobs{state}`` gauge: jobs per state (from the store, at scrape time);
- ``eif_steps_total``, ``eif_servo_iterations_total``: finished steps and servo iterations
  over every job in the store;
- ``eif_defects_total{kind}``: defects by kind (counted from the store at start-up, then
  as they are found);
- ``eif_perception_latency_seconds`` histogram: perception time per frame (the frame's
  ``timings_ms["total"]``);
- ``eif_http_requests_total{method,route,status}``: requests served.
"""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from eif_exec.events import DefectFound, Event, FrameEvent
from eif_exec.store.base import DEFECT_KINDS, JobStore

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
#: an upper bound on the defects counted at start-up, per kind
MAX_COUNTED = 10**9


class _StoreCollector(Collector):
    def __init__(self, store: JobStore) -> None:
        self.store = store

    def collect(self) -> Iterator[Metric]:
        jobs = GaugeMetricFamily("eif_jobs", "Jobs in the store by state", labels=["state"])
        for state, n in sorted(self.store.count_jobs_by_state().items()):
            jobs.add_metric([state], n)
        yield jobs
        totals = self.store.totals()
        yield CounterMetricFamily("eif_steps", "Finished steps of every job", value=totals.steps)
        yield CounterMetricFamily(
            "eif_servo_iterations", "Servo iterations of every job", value=totals.servo_iterations
        )


class Metrics:
    """The app's registry and the collectors fed by events and requests."""

    def __init__(self, store: JobStore) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(_StoreCollector(store))
        self.defects = Counter(
            "eif_defects", "Defects found, by kind", ["kind"], registry=self.registry
        )
        for kind in DEFECT_KINDS:
            self.defects.labels(kind).inc(len(store.defects(kind=kind, limit=MAX_COUNTED)))
        self.perception = Histogram(
            "eif_perception_latency_seconds",
            "Perception time per camera frame",
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.http = Counter(
            "eif_http_requests",
            "HTTP requests served",
            ["method", "route", "status"],
            registry=self.registry,
        )

    def on_event(self, event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            total = event.measurement.timings_ms.get("total") if event.measurement else None
            if total is not None:
                self.perception.observe(total / 1000.0)
        elif isinstance(event, DefectFound):
            self.defects.labels(event.defect_kind).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
