"""Build the whole report of one recording: every picture group, then report.md (the index).

    build_report(RECORDING, out=None, robot=None) -> Report

RECORDING is a log_XXXX folder, a `--record` folder (its newest log) or a legacy log_XXXX.npz. `out` defaults to
<log folder>/report/ (<name>_report/ beside a legacy .npz). A picture whose data the recording lacks (no chunks,
no states, ...) is not drawn; report.md says which and why. A log that was not closed cleanly (meta.json complete
false: killed, crashed, disk failure) is reported as far as it reached the disk, with a warning in report.md and
on every picture.
"""

from __future__ import annotations

import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path


from runtime.record_format import META, log_folders
from runtime.recorder import Recording, load_recording
from runtime.report import ensemble_weights, joints, policy_timing, safety_events, tracking
from runtime.report.common import Figure, format_value, time_end, time_origin
from runtime.report.settings import resolve_settings

REPORT_MD = "report.md"


class NotARecording(ValueError):
    """The path is not a cogact-run recording (the message names it and says why)."""


@dataclass(frozen=True)
class Picture:
    file: str
    title: str
    path: Path
    caption: str = ""


@dataclass
class Report:
    recording: Path
    out: Path
    complete: bool
    pictures: list[Picture] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (file, why it was not drawn)
    figures: list[tuple[str, Figure]] = field(default_factory=list)  # (group, figure)
    warnings: list[str] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)

    @property
    def index(self) -> Path:
        return self.out / REPORT_MD

    def figure(self, label: str) -> Figure:
        """The summary figure with this label (KeyError if the report has none)."""
        for _, f in self.figures:
            if f.label == label:
                return f
        raise KeyError(label)

    def summary_lines(self) -> list[str]:
        """What cogact-report prints: warnings, the pictures, the summary figures."""
        lines = [f"warning: {w}" for w in self.warnings]
        lines += [f"wrote {p.path}" for p in self.pictures] + [f"not drawn: {f}: {why}" for f, why in self.skipped]
        lines.append(f"wrote {self.index}")
        width = max((len(f.label) for _, f in self.figures), default=0)
        lines += [f"  {f.label:<{width}}  {f.text()}" for _, f in self.figures]
        return lines


def open_recording(path: str | Path) -> Recording:
    """load_recording, with anything that is not a recording as NotARecording naming the path."""
    p = Path(path)
    if not p.exists():
        raise NotARecording(f"{p}: no such file or folder")
    if p.is_dir() and not (p / META).exists() and not log_folders(p):
        raise NotARecording(f"{p}: not a recording (no {META} and no log_XXXX folders in it)")
    if p.is_file() and p.suffix != ".npz":
        raise NotARecording(f"{p}: not a recording (expected a log_XXXX folder, a --record folder or a log_XXXX.npz)")
    try:
        return load_recording(p)
    except KeyError as e:
        raise NotARecording(f"{p}: not a readable recording (it has no {e.args[0]!r} entry)") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise NotARecording(f"{p}: not a readable recording ({e})") from None


def default_out(rec: Recording) -> Path:
    """<log folder>/report, or <name>_report beside a legacy .npz."""
    assert rec.path is not None
    return rec.path.parent / f"{rec.path.stem}_report" if rec.path.suffix == ".npz" else rec.path / "report"


def _session_figures(rec: Recording, t0: float, t1: float) -> list[Figure]:
    out = [Figure("recorded span", t1 - t0, "s")]
    for stream, key in (("states", "state_t"), ("commands", "command_t"), ("actions", "action_t"),
                        ("chunks", "chunk_t_obs"), ("frames", "frame_t")):
        out.append(Figure(f"{stream} recorded", len(rec.arrays.get(key, ()))))
    return out


def _warnings(rec: Recording) -> list[str]:
    out = []
    if rec.crashed:
        out.append(f"{rec.path} was not closed cleanly (meta.json complete false: the session was killed, crashed, "
                   "lost power or its disk failed); this report shows what reached the disk up to its last flush")
    for name, n in sorted(rec.torn_bytes.items()):
        if n:
            out.append(f"{name}.bin ends with {n} bytes of a partly written record (ignored)")
    dropped = rec.meta.get("dropped") or {}
    lost = {k: v for k, v in dropped.items() if isinstance(v, int) and v}
    if lost:
        out.append("the recorder dropped samples it could not write in time: "
                   + ", ".join(f"{v} {k}" for k, v in lost.items()))
    return out


def build_report(recording: str | Path, out: str | Path | None = None, robot: str | None = None) -> Report:
    """Draw every picture the recording has data for into `out` and write report.md there.

    Raises NotARecording for a path that is not a recording; OSError when `out` cannot be written."""
    rec = open_recording(recording)
    out_dir = Path(out) if out is not None else default_out(rec)
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = resolve_settings(rec.meta, robot)
    report = Report(recording=rec.path, out=out_dir, complete=rec.complete, warnings=_warnings(rec))
    report.warnings += settings.notes
    bad = rec.crashed
    t0, t1 = time_origin(rec.arrays, rec.events), time_end(rec.arrays, rec.events)
    report.figures += [("session", f) for f in _session_figures(rec, t0, t1)]

    def drawn(file: str, title: str, path: Path, caption: str = "") -> None:
        report.pictures.append(Picture(file, title, path, caption))

    err = tracking.tracking_error(rec, settings.model, settings.tcp_frame)
    if err is None:
        report.skipped.append(("tracking_error.png", "no measured states or no commands (or no state inside the commands' time span)"))
    else:
        drawn("tracking_error.png", "Tracking error", tracking.plot_tracking(err, out_dir / "tracking_error.png", t0, bad),
              "commanded minus measured joint positions; TCP position error (mm) by forward kinematics")
        report.figures += [("tracking", f) for f in err.figures()]

    if settings.limits is None:
        for f in ("joint_positions.png", "joint_speeds.png"):
            report.skipped.append((f, "no joint limits: meta.json records none, no robot YAML or arm model is known"))
    else:
        stats = joints.joint_stats(rec, settings.limits)
        if stats is None:
            for f in ("joint_positions.png", "joint_speeds.png"):
                report.skipped.append((f, "no measured states (or their joint count differs from the limits')"))
        else:
            drawn("joint_positions.png", "Joint positions against limits",
                  joints.plot_joint_positions(rec, settings.limits, out_dir / "joint_positions.png", t0, bad),
                  "measured and commanded positions per joint, enforced range and vendor range")
            drawn("joint_speeds.png", "Joint speeds against limits",
                  joints.plot_joint_speeds(rec, settings.limits, out_dir / "joint_speeds.png", t0, bad),
                  "measured and commanded speeds per joint, enforced and vendor speed limits")
            report.figures += [("joints", f) for f in stats.figures()]
        report.sources.append(f"joint limits: {settings.limits.source}")

    pt = policy_timing.policy_timing(rec)
    if pt is None:
        report.skipped.append(("policy_timing.png", "no chunks and no executed actions"))
    else:
        drawn("policy_timing.png", "Policy latency and chunk age",
              policy_timing.plot_policy_timing(pt, out_dir / "policy_timing.png", t0, bad),
              "t_received - t_obs and infer_ms per chunk; action_t - t_obs per policy step")
        report.figures += [("policy", f) for f in pt.figures()]

    ew, why = ensemble_weights.ensemble_weights(rec, settings.ensemble)
    if ew is None:
        report.skipped.append(("ensemble_weights.png", why))
    else:
        drawn("ensemble_weights.png", "Adaptive ensemble weights",
              ensemble_weights.plot_ensemble_weights(ew, out_dir / "ensemble_weights.png", t0, bad),
              "chunks contributing per step and each one's weight, replayed with runtime/ensemble/adaptive.py")
        report.figures += [("ensemble", f) for f in ew.figures()]
        report.sources.append(f"ensemble: {ew.source}")

    ev = safety_events.summarize_events(rec.events)
    drawn("safety_events.png", "Safety events",
          safety_events.plot_safety_events(ev, out_dir / "safety_events.png", t0, t1, bad),
          "each event on its kind's row of the time axis; count per kind")
    report.figures += [("safety", f) for f in ev.figures()]

    report.index.write_text(render_markdown(report, rec, t0))
    return report


def render_markdown(report: Report, rec: Recording, t0: float) -> str:
    """report.md: what was recorded, warnings, the pictures, what was not drawn, the summary table, sources."""
    meta = rec.meta
    started = meta.get("started_unix")
    lines = [f"# Session report: {report.recording.name}", ""]
    lines.append(f"- recording: `{report.recording}`")
    lines.append(f"- instruction: {rec.instruction!r}")
    lines.append(f"- robot: {meta.get('robot', '?')} ({meta.get('model', '?')}), control {meta.get('control_hz', '?')} Hz, "
                 f"policy period {meta.get('policy_period_s', '?')} s, action frame {meta.get('action_frame', '?')}")
    if isinstance(started, (int, float)):
        lines.append(f"- started: {time.strftime('%Y-%m-%d %H:%M:%S %z', time.localtime(started))}")
    lines.append(f"- closed cleanly: {'yes' if rec.complete else '**NO: INCOMPLETE LOG**'}")
    lines.append(f"- time axis: seconds since the first recorded sample (runtime clock {t0:.3f} s)")
    lines.append("")
    if report.warnings:
        lines += ["## Warnings", ""] + [f"- **{w}**" for w in report.warnings] + [""]
    lines += ["## Pictures", ""]
    for p in report.pictures:
        lines.append(f"- [{p.title}]({p.file}): {p.caption}")
    lines.append("")
    for p in report.pictures:
        lines += [f"### {p.title}", "", f"![{p.title}]({p.file})", ""]
    if report.skipped:
        lines += ["## Not drawn", ""] + [f"- {f}: {why}" for f, why in report.skipped] + [""]
    lines += ["## Summary figures", "", "| group | figure | value | unit |", "|---|---|---|---|"]
    for group, f in report.figures:
        lines.append(f"| {group} | {f.label} | {format_value(f.value)} | {f.unit} |")
    lines.append("")
    lines.append("Percentiles: numpy.percentile (linear) over the finite values; formulas in runtime/report/*.py.")
    lines.append("")
    if report.sources:
        lines += ["## Sources", ""] + [f"- {s}" for s in report.sources] + [""]
    return "\n".join(lines)


def figures_from_markdown(text: str) -> dict[str, float]:
    """The summary table of a report.md back as {figure label: value} (n/a as NaN)."""
    out: dict[str, float] = {}
    in_table = False
    for line in text.splitlines():
        if line.startswith("| group | figure |"):
            in_table = True
            continue
        if in_table and line.startswith("|---"):
            continue
        if in_table and line.startswith("| "):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) >= 3:
                out[cells[1]] = float("nan") if cells[2] == "n/a" else float(cells[2])
        elif in_table:
            break
    return out
