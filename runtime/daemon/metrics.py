"""Prometheus metrics of the daemon, in a registry of its own (several services in one process never collide).

    vtgrasp_grasps_total{task, outcome}              grasp requests by outcome
    vtgrasp_attempts_total{committed, result}        closed grasps: committed and held / dropped, or rejected by the model
    vtgrasp_grasp_success_rate                       successes / finished requests (aborted ones excluded)
    vtgrasp_decision_seconds                         tactile frame in -> decision out (kinematics, encode, predict)
    vtgrasp_attempt_seconds                          one attempt, approach to lift or release
    vtgrasp_request_seconds                          one grasp request, end to end
    vtgrasp_plan_seconds                             the planner on one frame
    vtgrasp_device_health{device}                    0 ok, 1 degraded, 2 fault
    vtgrasp_device_staleness_seconds{device}         time since the device last reported success
    vtgrasp_tactile_dropped_fraction                 tactile frames lost on the link, recent window
    vtgrasp_state{state}                             1 for the daemon's current state
    vtgrasp_logged_attempts_total                    attempts committed to the dataset
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

LATENCY_BUCKETS_S = (0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.25, 0.5, 1.0)
SLOW_BUCKETS_S = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 60.0)
STATES = ("starting", "ready", "busy", "degraded", "fault", "stopping", "stopped")


class DaemonMetrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self, devices: tuple[str, ...]) -> None:
        r = self.registry = CollectorRegistry()
        self.grasps = Counter("vtgrasp_grasps", "Grasp requests by outcome", ["task", "outcome"], registry=r)
        self.attempts = Counter("vtgrasp_attempts", "Closed grasps by decision and result", ["committed", "result"], registry=r)
        self.success_rate = Gauge("vtgrasp_grasp_success_rate", "Successful / finished grasp requests (aborted excluded)",
                                  registry=r)
        self.decision = Histogram("vtgrasp_decision_seconds", "Tactile frame in -> decision out", buckets=LATENCY_BUCKETS_S,
                                  registry=r)
        self.attempt_s = Histogram("vtgrasp_attempt_seconds", "One attempt, approach to lift or release", buckets=SLOW_BUCKETS_S,
                                   registry=r)
        self.request_s = Histogram("vtgrasp_request_seconds", "One grasp request, end to end", buckets=SLOW_BUCKETS_S, registry=r)
        self.plan_s = Histogram("vtgrasp_plan_seconds", "Planner time per frame", buckets=SLOW_BUCKETS_S, registry=r)
        self.device_health = Gauge("vtgrasp_device_health", "0 ok, 1 degraded, 2 fault", ["device"], registry=r)
        self.staleness = Gauge("vtgrasp_device_staleness_seconds", "Seconds since the device last reported success",
                               ["device"], registry=r)
        self.dropped = Gauge("vtgrasp_tactile_dropped_fraction", "Tactile frames lost on the link (recent window)", registry=r)
        self.state = Gauge("vtgrasp_state", "1 for the daemon's current state", ["state"], registry=r)
        self.logged = Counter("vtgrasp_logged_attempts", "Attempts committed to the dataset", registry=r)
        self._finished = 0
        self._succeeded = 0
        for d in devices:
            self.device_health.labels(device=d).set(2)
            self.staleness.labels(device=d).set(float("nan"))
        for s in STATES:
            self.state.labels(state=s).set(0)

    def set_state(self, state: str) -> None:
        for s in STATES:
            self.state.labels(state=s).set(1 if s == state else 0)

    def grasp_finished(self, task: str | None, outcome: str) -> None:
        self.grasps.labels(task=task or "none", outcome=outcome).inc()
        if outcome in ("success", "failure"):
            self._finished += 1
            self._succeeded += outcome == "success"
            self.success_rate.set(self._succeeded / self._finished)

    def attempt(self, *, committed: bool, held: bool | None, decision_s: float, attempt_s: float) -> None:
        result = "rejected" if not committed else ("held" if held else "dropped")
        self.attempts.labels(committed=str(committed).lower(), result=result).inc()
        self.decision.observe(decision_s)
        self.attempt_s.observe(attempt_s)

    def render(self) -> bytes:
        return generate_latest(self.registry)


__all__ = ["DaemonMetrics"]
