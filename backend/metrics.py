"""Server metrics in the Prometheus text exposition format (`GET /metrics`)."""
from __future__ import annotations

from collections import Counter

BUCKETS = (0.025, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.5, 2.5, 5.0, 10.0)


class Histogram:
    def __init__(self):
        self.counts = [0] * (len(BUCKETS) + 1)
        self.total = 0.0

    def observe(self, seconds: float) -> None:
        self.counts[next((i for i, b in enumerate(BUCKETS) if seconds <= b), len(BUCKETS))] += 1
        self.total += seconds

    def lines(self, name: str, labels: str) -> list[str]:
        out, running = [], 0
        for bound, count in zip((*BUCKETS, "+Inf"), self.counts):
            running += count
            out.append(f'{name}_bucket{{{labels}{"," if labels else ""}le="{bound}"}} {running}')
        return out + [f"{name}_sum{{{labels}}} {self.total:.6f}", f"{name}_count{{{labels}}} {running}"]


class Metrics:
    def __init__(self):
        self.inference: dict[str, Histogram] = {}
        self.messages = Counter()
        self.errors = Counter()

    def observe(self, op: str, seconds: float) -> None:
        self.inference.setdefault(op, Histogram()).observe(seconds)

    def render(self, gauges: dict[str, tuple[str, float]]) -> str:
        lines = ["# HELP sens_inference_seconds Model work per operation (sketch network, refinement, meshing).",
                 "# TYPE sens_inference_seconds histogram"]
        for op, h in sorted(self.inference.items()):
            lines += h.lines("sens_inference_seconds", f'op="{op}"')
        lines += ["# HELP sens_messages_total Client messages applied, by operation.", "# TYPE sens_messages_total counter"]
        lines += [f'sens_messages_total{{op="{op}"}} {n}' for op, n in sorted(self.messages.items())]
        lines += ["# HELP sens_errors_total Client messages refused, by error code.", "# TYPE sens_errors_total counter"]
        lines += [f'sens_errors_total{{code="{code}"}} {n}' for code, n in sorted(self.errors.items())]
        for name, (help_text, value) in gauges.items():
            lines += [f"# HELP {name} {help_text}", f"# TYPE {name} gauge", f"{name} {value}"]
        return "\n".join(lines) + "\n"
