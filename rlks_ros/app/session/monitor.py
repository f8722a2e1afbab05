"""The session's monitor node and its terminal: the progress line or rich table per cycle (each
phase's errors), the stop criterion, the step-mode prompt."""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rich.console import Console
from rich.live import Live
from rich.table import Table
from rlks_msgs.msg import GaitFeatures, TunerStatus
from std_srvs.srv import Trigger

from rlks_ros.contract import PHASE_NAMES
from rlks_ros.rosutil import (
    FEATURES,
    STATUS,
    STREAM_QOS,
    estimate_of,
)

from .config import SessionConfig

Approver = Callable[[str], "bool | None"]
"""Asked before a command is sent in step mode: True sends it, False rejects it, None quits."""


def terminal_approver(prompt: str) -> bool | None:
    """Ask at the terminal: y = approve, n = reject, q or end of input = stop."""
    while True:
        try:
            answer = input(prompt + " apply? [y/n/q] ").strip().lower()
        except EOFError:
            return None
        if answer in ("y", "yes"):
            return True
        if answer in ("n", "no"):
            return False
        if answer in ("q", "quit"):
            return None


def _progress_line(st: Any, feats: Any | None) -> str:
    tol = sum(bool(v) for v in st.in_tolerance)
    line = f"cycle {st.cycle:4d} | trial {st.trial:2d}"
    est = estimate_of(st)
    if est is not None:  # the person's mean gait, with its standard error
        mean, se, n = est
        pe = " ".join(f"{m:+4.1f}+-{s:.1f}" for m, s in zip(mean[:, 0], se[:, 0], strict=True))
        de = " ".join(f"{m:+3.0f}+-{s:.0f}" for m, s in zip(mean[:, 1], se[:, 1], strict=True))
        line += f" | mean of {n:2d}: peak err [{pe}] deg | dur err [{de}] ms"
    elif feats is not None:
        pe = " ".join(f"{np.rad2deg(v):+5.1f}" for v in feats.peak_angle_error)
        de = " ".join(f"{1e3 * v:+4.0f}" for v in feats.duration_error)
        line += f" | peak err [{pe}] deg | dur err [{de}] ms"
    line += (f" | in tol {tol}/4 | alpha {st.alpha:.3f} | knowledge "
             f"{'yes' if st.knowledge_available else 'no'}")
    if st.success:
        line += " | SUCCESS"
    return line


def _progress_table(st: Any, feats: Any | None, cfg: SessionConfig) -> Table:
    """The live progress on a terminal (rich): one row per phase, the run's state in the title."""
    title = (f"cycle {st.cycle} of at most {cfg.cycles} | trial {st.trial} | alpha {st.alpha:.3f} | "
             f"knowledge {'yes' if st.knowledge_available else 'no'}"
             + (" | [bold green]SUCCESS[/]" if st.success else ""))
    est = estimate_of(st)
    table = Table(title=title + (f" | mean gait of {est[2]} cycles at this impedance" if est else ""),
                  title_justify="left")
    cols = ["phase", "peak error (deg)", "duration error (ms)"]
    if est is not None:
        cols += ["mean peak error +- SE (deg)", "mean duration error +- SE (ms)"]
    for col in (*cols, "in tolerance", "cost"):
        table.add_column(col, justify="right")
    for p, name in enumerate(PHASE_NAMES):
        pe = f"{np.rad2deg(feats.peak_angle_error[p]):+.2f}" if feats is not None else "-"
        de = f"{1e3 * feats.duration_error[p]:+.0f}" if feats is not None else "-"
        ok = "[green]yes[/]" if st.in_tolerance[p] else "[red]no[/]"
        row = [name, pe, de]
        if est is not None:
            mean, se, _ = est
            row += [f"{mean[p, 0]:+.2f} +- {se[p, 0]:.2f}", f"{mean[p, 1]:+.0f} +- {se[p, 1]:.0f}"]
        table.add_row(*row, ok, f"{st.cost[p]:.3f}")
    return table


class _Monitor:
    """Watches tuner_status and gait_features; decides when the session is done."""

    def __init__(self, node: Any, cfg: SessionConfig, out: Callable[[str], None],
                 progress: bool, approver: Approver | None,
                 on_done: Callable[[], None] | None = None) -> None:

        self.node, self.cfg, self.out, self.progress = node, cfg, out, progress
        self.tty = bool(getattr(sys.stdout, "isatty", lambda: False)())
        self._live = (Live(console=Console(), refresh_per_second=8, transient=True)
                      if progress and self.tty and approver is None and out is _write else None)
        self.live_used = self._live is not None
        if self._live is not None:
            self._live.start()
        self.features: dict[int, Any] = {}
        self.handled = 0
        self.knowledge_cycles = 0
        self.trials = 1
        self.sources: list[tuple[int, str]] = []
        """(first cycle, source) whenever the status names another source than before."""
        self.success_cycle: int | None = None
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.last_status: Any = None
        self._stop_reason = ""
        self.on_done = on_done
        node.create_subscription(TunerStatus, STATUS, self._on_status, STREAM_QOS)
        node.create_subscription(GaitFeatures, FEATURES, self._on_features, STREAM_QOS)
        self.approver = approver
        self._prompts: queue.Queue[str | None] = queue.Queue()
        self._answers: queue.Queue[bool | None] = queue.Queue()
        if approver is not None:
            self._approve = node.create_client(Trigger, "tuner/approve")  # the tuner's ~/approve
            self._reject = node.create_client(Trigger, "tuner/reject")
            self._thread = threading.Thread(target=self._ask_loop, daemon=True, name="step-prompt")
            self._thread.start()
            node.create_timer(0.05, self._poll_answers)

    def _on_features(self, msg: Any) -> None:
        self.features[int(msg.cycle)] = msg
        for k in [k for k in self.features if k < msg.cycle - 20]:
            del self.features[k]

    @property
    def stop_reason(self) -> str:
        return self._stop_reason

    @stop_reason.setter
    def stop_reason(self, reason: str) -> None:
        if reason and not self._stop_reason:
            self._stop_reason = reason
            if self.on_done is not None:
                self.on_done()

    def _on_status(self, st: Any) -> None:
        if self.done:
            return  # cycles after the stop decision are recorded, not counted
        if st.awaiting_approval:
            if self.approver is not None:
                self._newline()
                self._prompts.put(f"cycle {st.cycle}: {st.message}")
            return
        now = time.monotonic()
        self.first_t = self.first_t if self.first_t is not None else now
        self.last_t = now
        self.handled += 1
        self.knowledge_cycles += bool(st.knowledge_available)
        self.trials = max(self.trials, int(st.trial))
        self.last_status = st
        if st.source and (not self.sources or self.sources[-1][1] != st.source):
            self.sources.append((int(st.cycle), str(st.source)))
        if st.success and self.success_cycle is None:
            self.success_cycle = int(st.cycle)
        if self.progress:
            line = _progress_line(st, self.features.get(int(st.cycle)))
            if self.approver is not None:  # prompts interleave: one line per cycle
                self.out("\n" + line + "\n")
            elif self._live is not None:
                self._live.update(_progress_table(st, self.features.get(int(st.cycle)), self.cfg))
            elif st.cycle % 10 == 0 or st.success:
                self.out(line + "\n")
        if self.success_cycle is not None and self.cfg.stop_on_success:
            self.stop_reason = "success"
        elif self.handled >= self.cfg.cycles:
            self.stop_reason = "cycle budget spent"

    def _newline(self) -> None:
        if self.progress and self.tty and self._live is None:
            self.out("\n")

    def _ask_loop(self) -> None:
        while True:
            prompt = self._prompts.get()
            if prompt is None:
                return
            self._answers.put(self.approver(prompt))

    def _poll_answers(self) -> None:

        try:
            answer = self._answers.get_nowait()
        except queue.Empty:
            return
        if answer is None:
            self.stop_reason = "stopped by the operator"
            return
        client = self._approve if answer else self._reject
        if not client.service_is_ready():
            self.out("approve/reject service not available\n")
            return
        client.call_async(Trigger.Request())

    def close(self) -> None:
        if self.approver is not None:
            self._prompts.put(None)
        if self._live is not None:
            self._live.stop()
            self._live = None

    @property
    def done(self) -> bool:
        return bool(self.stop_reason)


# --------------------------------------------------------------------------------------------


def _write(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()
