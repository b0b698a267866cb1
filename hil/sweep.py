"""``hil sweep``: one experiment over many seeds and settings, run in parallel, aggregated.

A sweep is the cartesian product of its ``--set`` variants × its seeds. Each variant is a small
experiment file that ``extends:`` the original (written into the sweep folder and loaded by the
normal loader, so a bad key or value is the usual ``file:line: field: message``); each job is
the ordinary runner on one variant and one seed, in its own result folder
``SWEEP_DIR/<variant>/seed-<n>/``, in a worker process: a local process pool, or the workers of
a Dask cluster (``dask.distributed``) given its scheduler's address. ``sweep.json`` (every
job's status and metrics, and per variant × run × metric n, mean, sd, min, max; per check its
pass rate) is rewritten atomically as each job ends.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml

from hil.errors import HilError
from hil.summary import write_summary

SWEEP_FILE = "sweep.json"
STOP_FILE = ".stop"  # present: jobs not yet started are skipped (an interrupted sweep)
_SAFE = re.compile(r"[^A-Za-z0-9_.=+-]")
_KEY_PART = re.compile(r"^[A-Za-z0-9_>-][A-Za-z0-9_> -]*$")
MAX_JOBS = 100_000


# ----------------------------------------------------------------------------- the command line
def parse_seeds(text: str) -> list[int]:
    """``1..50``, ``7``, ``1,3,9`` or ``1..5,10..12``: the seeds, in order, each once."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("..")
        try:
            first, last = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            raise HilError(f"--seeds {text}: '{part}' is not an integer or a range FIRST..LAST "
                           "(e.g. 1..50)") from None
        if first < 0 or last >= 2 ** 63:
            raise HilError(f"--seeds {text}: seeds are integers in 0 … 2**63 - 1")
        if first > last:
            raise HilError(f"--seeds {text}: the range {part} is empty ({first} > {last}); "
                           f"write {last}..{first}")
        if last - first + len(seeds) >= MAX_JOBS:
            raise HilError(f"--seeds {text}: more than {MAX_JOBS:,} seeds")
        seeds.extend(range(first, last + 1))
    repeated = sorted(s for s, n in _counts(seeds).items() if n > 1)
    if repeated:
        raise HilError(f"--seeds {text}: seed {repeated[0]} is given twice")
    return seeds


def _counts(values: Iterable[int]) -> dict[int, int]:
    out: dict[int, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def parse_jobs(text: str | int | None) -> int:
    """``--jobs N``: N >= 1 worker processes (default: the CPU count)."""
    if text is None:
        return os.cpu_count() or 1
    try:
        n = int(text)
    except ValueError:
        raise HilError(f"--jobs {text}: not an integer") from None
    if n < 1:
        raise HilError(f"--jobs {text}: at least 1 job at a time")
    return n


@dataclass(frozen=True)
class Setting:
    """One ``--set KEY=V1,V2,...``: a dotted key of the experiment file and its values."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]

    @property
    def path(self) -> list[str]:
        return self.key.split(".")


def split_values(text: str) -> list[str]:
    """``1,2,[3, 4],{a: 1, b: 2},'x,y'`` → the five values: commas inside brackets, braces or
    quotes do not split."""
    parts: list[str] = []
    cur: list[str] = []
    depth, quote = 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur).strip())
    return parts


def parse_setting(text: str) -> Setting:
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise HilError(f"--set {text}: expected KEY=V1,V2,... (e.g. controllers.CA.k_1_s=1,2)")
    parts = key.split(".")
    if not all(_KEY_PART.match(p) for p in parts):
        raise HilError(f"--set {text}: '{key}' is not a dotted key of the experiment file "
                       "(mapping keys joined by '.')")
    if parts[0] == "seed":
        raise HilError(f"--set {text}: the seed is swept by --seeds, not --set")
    if parts[0] == "extends":
        raise HilError(f"--set {text}: 'extends' cannot be swept (each variant extends the "
                       "experiment file)")
    texts = split_values(rest)
    values = []
    for t in texts:
        if not t:
            raise HilError(f"--set {text}: an empty value (values are separated by ',')")
        try:
            values.append(yaml.safe_load(t))
        except yaml.YAMLError as exc:
            raise HilError(f"--set {text}: '{t}' is not a YAML value "
                           f"({str(exc).splitlines()[0]})") from None
    if len(set(texts)) != len(texts):
        raise HilError(f"--set {text}: a value is given twice")
    return Setting(key, tuple(values), tuple(texts))


def check_settings(settings: Sequence[Setting]) -> None:
    """No key twice, and none inside another (``a.b`` and ``a.b.c``)."""
    for i, a in enumerate(settings):
        for b in settings[i + 1:]:
            short, long_ = sorted((a.path, b.path), key=len)
            if long_[:len(short)] == short:
                raise HilError(f"--set {a.key} and --set {b.key}: the same setting twice "
                               "(give every value in one --set KEY=V1,V2,...)")


# ------------------------------------------------------------------------------- the variants
@dataclass(frozen=True)
class Variant:
    name: str
    values: dict[str, Any]  # dotted key -> value
    texts: dict[str, str]   # dotted key -> the value as given
    file: Path              # the experiment file its jobs load


@dataclass(frozen=True)
class Job:
    """One run of the ordinary runner: picklable, every path absolute (a Dask worker on
    another machine needs the sweep folder at the same path)."""

    variant: str
    seed: int
    experiment_file: str
    out: str
    stop_file: str = ""

    @property
    def key(self) -> str:
        return f"{self.variant}/seed-{self.seed}"


def variant_name(texts: dict[str, str], index: int, taken: set[str]) -> str:
    """``controllers.CA.k_1_s=2+period_s=0.05``; ``v<index>`` if that is too long or taken."""
    if not texts:
        return "base"
    name = _SAFE.sub("_", "+".join(f"{k}={v}" for k, v in texts.items()))
    if len(name) > 100 or name in taken or name.startswith("."):
        name = f"v{index:03d}"
    return name


def nested(values: dict[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "a.c": 2}`` → ``{"a": {"b": 1, "c": 2}}``."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def write_variant(folder: Path, original: Path, texts: dict[str, str],
                  values: dict[str, Any]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "experiment.yaml"
    head = "".join(f"# --set {k}={v}\n" for k, v in texts.items())
    body = yaml.safe_dump({"extends": str(original.resolve()), **nested(values)},
                          sort_keys=False, allow_unicode=True)
    path.write_text(f"# a variant of hil sweep: {original}\n{head}{body}", encoding="utf-8")
    return path


def make_variants(original: Path, settings: Sequence[Setting], out: Path) -> list[Variant]:
    """The cartesian product of the settings, each written and validated by the loader (all
    valid, or the first error). Without settings: the original file itself."""
    from hil.experiment import load_experiment

    if not settings:
        load_experiment(original)
        return [Variant("base", {}, {}, original.resolve())]
    variants: list[Variant] = []
    taken: set[str] = set()
    for i, combo in enumerate(itertools.product(*(range(len(s.values)) for s in settings))):
        values = {s.key: s.values[j] for s, j in zip(settings, combo, strict=True)}
        texts = {s.key: s.texts[j] for s, j in zip(settings, combo, strict=True)}
        name = variant_name(texts, i + 1, taken)
        taken.add(name)
        file = write_variant(out / name, original, texts, values)
        load_experiment(file)
        variants.append(Variant(name, values, texts, file.resolve()))
    return variants


def _invalid(path: Path) -> bool:
    """An earlier sweep that ended before any job (bad input, no scheduler): nothing to keep."""
    import json

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return bool(doc.get("status") == "invalid" or
                    (doc.get("status") == "failed" and doc.get("jobs_done") == 0))
    except (OSError, ValueError, AttributeError):
        return False


def prepare_sweep_folder(out: Path, overwrite: bool) -> Path:
    """An empty sweep folder: one holding an earlier sweep is replaced only with
    ``overwrite``; a non-empty folder that is no sweep is never touched."""
    import shutil

    if out.exists() and not out.is_dir():
        raise HilError(f"--out {out}: is a file, not a folder")
    if out.exists() and any(out.iterdir()):
        if not (out / SWEEP_FILE).exists():
            raise HilError(f"--out {out}: the folder is not empty and holds no hil sweep; "
                           "choose an empty or new folder")
        if not overwrite and not _invalid(out / SWEEP_FILE):
            raise HilError(f"--out {out}: holds an earlier sweep; pass --overwrite to replace "
                           "it, or choose another folder")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
    return out


# ------------------------------------------------------------------------------------ the job
def run_job(job: Job) -> dict[str, Any]:
    """Run one job with the ordinary runner (in a worker process); what ``sweep.json`` keeps of
    it. A bus port taken by another job between its probe and its use is retried once."""
    if job.stop_file and Path(job.stop_file).exists():
        return {"status": "cancelled", "runs": [], "checks": [], "wall_time_s": 0.0}
    _BUSY.set()
    try:
        result = _run_once(job, overwrite=False)
        if result["status"] == "failed" and _port_clash(result):
            result = _run_once(job, overwrite=True)
            result["retried"] = True
        return result
    finally:
        _BUSY.clear()


def _port_clash(result: dict[str, Any]) -> bool:
    texts = [result.get("error", "")] + [r.get("detail", "") for r in result.get("runs", [])]
    return any("address already in use" in t.lower() or "os error 98" in t.lower()
               for t in texts)


def _run_once(job: Job, overwrite: bool) -> dict[str, Any]:
    from hil.experiment import load_experiment
    from hil.report import load_summary
    from hil.runner import Runner, RunOptions

    t0 = time.perf_counter()
    out = Path(job.out)
    error = ""
    try:
        exp = load_experiment(job.experiment_file)
        summary = Runner(exp, RunOptions(out=out, seed=job.seed, progress=False,
                                         overwrite=overwrite)).run()
    except Exception as exc:  # noqa: BLE001 - one job's failure is the sweep's data
        error = (str(exc).splitlines() or [type(exc).__name__])[0]
        try:
            summary = load_summary(out)
        except HilError:
            summary = {"status": "failed", "runs": [], "checks": []}
    status = "failed" if error else str(summary.get("status", "failed"))
    runs = [{"run": r.get("folder") or f"{r['case']}-{r['controller']}", "case": r["case"],
             "controller": r["controller"], "status": r.get("status", ""),
             "metrics": r.get("metrics", {}),
             **({"detail": r["detail"]} if r.get("detail") else {})}
            for r in summary.get("runs", [])]
    checks = [{"name": c["name"], "passed": bool(c["passed"])} for c in summary.get("checks", [])]
    return {"status": status, "runs": runs, "checks": checks,
            "wall_time_s": round(time.perf_counter() - t0, 3),
            **({"error": error} if error else {})}


# ---------------------------------------------------------------------------- the aggregate
def stats(values: Sequence[float]) -> dict[str, Any]:
    """n, mean, sample sd (None below two values), min, max of the finite values."""
    xs = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    n = len(xs)
    if not n:
        return {"n": 0, "mean": None, "sd": None, "min": None, "max": None}
    mean = math.fsum(xs) / n
    sd = math.sqrt(math.fsum((x - mean) ** 2 for x in xs) / (n - 1)) if n > 1 else None
    return {"n": n, "mean": mean, "sd": sd, "min": min(xs), "max": max(xs)}


def aggregate(jobs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per variant: per run label and metric the stats over the seeds whose run completed;
    per check the pass rate over the completed jobs."""
    out: dict[str, Any] = {}
    for job in jobs:
        if job["status"] in ("pending", "cancelled"):
            continue
        var = out.setdefault(job["variant"], {"runs": {}, "checks": {}})
        for run in job.get("runs", []):
            if run.get("status") != "completed":
                continue
            entry = var["runs"].setdefault(run["run"], {"case": run["case"],
                                                        "controller": run["controller"],
                                                        "values": {}})
            for metric, value in run.get("metrics", {}).items():
                entry["values"].setdefault(metric, []).append(value)
        if job["status"] != "completed":
            continue  # an interrupted or failed job's checks judge part of its runs
        for check in job.get("checks", []):
            c = var["checks"].setdefault(check["name"], {"n": 0, "passed": 0})
            c["n"] += 1
            c["passed"] += int(check["passed"])
    for var in out.values():
        for entry in var["runs"].values():
            entry["metrics"] = {m: stats(v) for m, v in entry.pop("values").items()}
        for c in var["checks"].values():
            c["pass_rate"] = c["passed"] / c["n"] if c["n"] else None
    return out


@dataclass
class SweepRecord:
    """``sweep.json``, rewritten atomically after every finished job."""

    path: Path
    head: dict[str, Any]
    jobs: list[dict[str, Any]]
    index: dict[str, int] = field(default_factory=dict)
    t0: float = field(default_factory=time.perf_counter)

    def __post_init__(self) -> None:
        self.index = {f"{j['variant']}/seed-{j['seed']}": i for i, j in enumerate(self.jobs)}

    def finish_job(self, job: Job, result: dict[str, Any]) -> dict[str, Any]:
        entry = self.jobs[self.index[job.key]]
        entry.update(result)
        self.write("running")
        return entry

    def done(self) -> int:
        return sum(j["status"] not in ("pending", "cancelled") for j in self.jobs)

    def write(self, status: str) -> dict[str, Any]:
        counts = _counts_of(j["status"] for j in self.jobs)
        data = {**self.head, "status": status,
                **({"pid": os.getpid()} if status == "running" else {}),
                "jobs_total": len(self.jobs),
                "jobs_done": self.done(), "job_status": counts,
                "wall_time_s": round(time.perf_counter() - self.t0, 3),
                "aggregate": aggregate(self.jobs), "jobs": self.jobs}
        return write_summary(self.path, data)


def _counts_of(items: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for s in items:
        out[s] = out.get(s, 0) + 1
    return out


# ------------------------------------------------------------------------------- the engines
OnResult = Callable[[Job, dict[str, Any]], None]


_BUSY = threading.Event()  # a pool worker is inside a job


def _worker_init() -> None:
    """A pool worker: its own process group (a terminal's Ctrl-C reaches the sweep, which
    forwards it once), SIGINT ignored between jobs (the runner installs its own in a run), and
    a watch on the sweep: if it dies (SIGKILL), the job's run is stopped cleanly and the worker
    leaves (a pool's worker would otherwise wait for work forever)."""
    os.setpgrp()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True,
                     name="hil-sweep-orphan-watch").start()


def _watch_parent(parent: int, poll_s: float = 0.5, grace_s: float = 60.0) -> None:
    while os.getppid() == parent:
        time.sleep(poll_s)
    if _BUSY.is_set():
        os.kill(os.getpid(), signal.SIGINT)  # the runner stops every robot, records the stop
        deadline = time.monotonic() + grace_s
        while _BUSY.is_set() and time.monotonic() < deadline:
            time.sleep(0.1)
    os._exit(1)


def _failed(exc: BaseException) -> dict[str, Any]:
    text = (str(exc).splitlines() or [""])[0]
    return {"status": "failed", "runs": [], "checks": [], "wall_time_s": 0.0,
            "error": f"{type(exc).__name__}: {text}" if text else type(exc).__name__}


def run_pool(jobs: Sequence[Job], n_jobs: int, on_result: OnResult, stop_file: Path) -> None:
    """Every job on a local pool of ``n_jobs`` processes (spawned: no forked Zenoh runtime)."""
    import multiprocessing
    from concurrent.futures import Future, ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx,
                             initializer=_worker_init) as pool:
        futures: dict[Future[dict[str, Any]], Job] = {pool.submit(run_job, j): j for j in jobs}
        try:
            for fut in as_completed(futures):
                on_result(futures[fut], _result(fut))
        except KeyboardInterrupt:
            stop_file.touch()  # a job already handed to a worker is skipped there
            running = [f for f in futures if not f.cancel() and not f.done()]
            for proc in list(getattr(pool, "_processes", {}).values()):
                _signal(proc.pid, signal.SIGINT)
            try:
                for fut in as_completed(running, timeout=60):
                    on_result(futures[fut], _result(fut))
            except TimeoutError:
                pass  # a job that does not stop stays pending in sweep.json
            raise


def _result(fut: Any) -> dict[str, Any]:
    try:
        result: dict[str, Any] = fut.result()
        return result
    except Exception as exc:  # noqa: BLE001 - a worker that died is a failed job
        return _failed(exc)


def _signal(pid: int | None, sig: int) -> None:
    if pid:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def run_dask(jobs: Sequence[Job], scheduler: str, on_result: OnResult, stop_file: Path) -> None:
    """Every job on the workers of the Dask cluster at ``scheduler`` (``tcp://HOST:PORT``)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise HilError("--scheduler needs dask.distributed: pip install 'hil[cluster]'") from None
    import uuid

    try:
        client = Client(scheduler, timeout=10, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise HilError(f"--scheduler {scheduler}: cannot reach a Dask scheduler "
                       f"({(str(exc).splitlines() or [type(exc).__name__])[0]})") from None
    tag = uuid.uuid4().hex[:8]
    with client:
        futures = {client.submit(run_job, j, key=f"hil-sweep-{tag}-{j.key}", pure=False): j
                   for j in jobs}
        try:
            for fut in as_completed(list(futures), loop=client.loop):
                on_result(futures[fut], _result(fut))
        except KeyboardInterrupt:
            stop_file.touch()
            client.cancel([f for f in futures if not f.done()])
            raise


@contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP end a sweep as Ctrl-C does (a valid sweep.json, workers stopped)."""
    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    try:
        old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGHUP)}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# -------------------------------------------------------------------------------- the sweep
@dataclass
class SweepPlan:
    experiment: Path
    name: str
    out: Path
    seeds: list[int]
    settings: list[Setting]
    variants: list[Variant]
    jobs: list[Job]


def plan_sweep(experiment: Path, seeds: Sequence[int], settings: Sequence[Setting],
               out: Path | None = None, overwrite: bool = False) -> SweepPlan:
    """Check the input, write and validate the variants, list the jobs (nothing runs)."""
    from hil.experiment import load_experiment

    check_settings(settings)
    n = len(seeds) * math.prod(len(s.values) for s in settings)
    if n > MAX_JOBS:
        raise HilError(f"the sweep has {n:,} jobs (at most {MAX_JOBS:,})")
    name = load_experiment(experiment).name  # the original is valid before a folder is made
    folder = prepare_sweep_folder(out or Path("results") / f"{name}-sweep", overwrite)
    try:
        variants = make_variants(experiment, settings, folder)
    except HilError as exc:  # the variant files stay for a look; a rerun replaces them
        write_summary(folder / SWEEP_FILE, {"sweep": name, "status": "invalid",
                                            "error": str(exc), "jobs": []})
        raise
    root = folder.resolve()
    jobs = [Job(v.name, s, str(v.file), str(root / v.name / f"seed-{s}"),
                str(root / STOP_FILE)) for v in variants for s in seeds]
    return SweepPlan(experiment, name, folder, list(seeds), list(settings), variants, jobs)


def run_sweep(plan: SweepPlan, n_jobs: int = 1, scheduler: str | None = None,
              on_job: Callable[[dict[str, Any], int, int], None] | None = None) -> dict[str, Any]:
    """Run every job of ``plan`` (pool, or Dask at ``scheduler``); the final ``sweep.json``."""
    head = {"sweep": plan.name, "experiment_file": str(plan.experiment.resolve()),
            "engine": "dask" if scheduler else "pool",
            **({"scheduler": scheduler} if scheduler else {"workers": n_jobs}),
            "seeds": plan.seeds, "set": {s.key: list(s.texts) for s in plan.settings},
            "variants": [{"name": v.name, "set": v.texts, "file": str(v.file)}
                         for v in plan.variants]}
    entries = [{"variant": j.variant, "seed": j.seed, "folder": f"{j.variant}/seed-{j.seed}",
                "status": "pending"} for j in plan.jobs]
    record = SweepRecord(plan.out / SWEEP_FILE, head, entries)
    record.write("running")

    def on_result(job: Job, result: dict[str, Any]) -> None:
        entry = record.finish_job(job, result)
        if on_job is not None:
            on_job(entry, record.done(), len(plan.jobs))

    try:
        with _terminate_as_interrupt():
            if scheduler:
                run_dask(plan.jobs, scheduler, on_result, plan.out / STOP_FILE)
            else:
                run_pool(plan.jobs, n_jobs, on_result, plan.out / STOP_FILE)
    except KeyboardInterrupt:
        (plan.out / STOP_FILE).touch()
        return record.write("interrupted")
    except BaseException as exc:  # the engine broke: sweep.json says so, the error goes on
        record.head["error"] = (str(exc).splitlines() or [type(exc).__name__])[0]
        record.write("failed")
        raise
    final = "completed" if all(j["status"] == "completed" for j in entries) else "failed"
    return record.write(final)


# ------------------------------------------------------------------------- table and plot
def _num(value: Any) -> str:
    from hil.report import _num as num

    return num(value)


def format_sweep(sweep: dict[str, Any]) -> str:
    """The terminal table: per variant, run and metric n and mean ± sd [min, max]; then the
    checks' pass rates."""
    rows = [("variant", "case", "controller", "metric", "n", "mean ± sd", "min", "max")]
    check_rows = []
    for vname, var in sweep.get("aggregate", {}).items():
        for entry in var["runs"].values():
            for metric, s in entry["metrics"].items():
                rows.append((vname, entry["case"], entry["controller"], metric, str(s["n"]),
                             f"{_num(s['mean'])} ± {_num(s['sd'])}", _num(s["min"]),
                             _num(s["max"])))
        for cname, c in var["checks"].items():
            rate = "-" if c["pass_rate"] is None else f"{100 * c['pass_rate']:.0f} %"
            check_rows.append(f"  {vname}: {rate:>5} ({c['passed']}/{c['n']}) {cname}")
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"sweep {sweep.get('sweep', '')}: {sweep.get('jobs_done', 0)}/"
             f"{sweep.get('jobs_total', 0)} jobs done ({_status_line(sweep)}), "
             f"{sweep.get('wall_time_s', 0):.1f} s"]
    for i, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if j < 4 else c.rjust(w)
                               for j, (c, w) in enumerate(zip(row, widths, strict=True))))
        if i == 0:
            lines.append("  ".join("-" * w for w in widths))
    if check_rows:
        lines += ["", "checks passed (per variant, over the seeds):", *check_rows]
    failed = [j for j in sweep.get("jobs", []) if j["status"] == "failed"]
    for j in failed[:5]:
        lines.append(f"failed: {j['folder']}: {j.get('error') or _first_detail(j)}")
    if len(failed) > 5:
        lines.append(f"failed: … and {len(failed) - 5} more (sweep.json)")
    return "\n".join(lines)


def _status_line(sweep: dict[str, Any]) -> str:
    return ", ".join(f"{n} {s}" for s, n in sweep.get("job_status", {}).items())


def _first_detail(job: dict[str, Any]) -> str:
    for run in job.get("runs", []):
        if run.get("detail"):
            return f"{run['run']}: {run['detail']}"
    return "see its summary.json"


def plot_sweep(sweep: dict[str, Any], path: Path) -> Path | None:
    """One figure: per metric, mean ± sd bars of every run (case-controller), a bar per
    variant; the seeds' values as dots."""
    agg = sweep.get("aggregate", {})
    metrics = list(dict.fromkeys(m for var in agg.values() for e in var["runs"].values()
                                 for m in e["metrics"]))
    labels = list(dict.fromkeys(r for var in agg.values() for r in var["runs"]))
    if not metrics or not labels:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.6 * nrows), squeeze=False)
    points = _points(sweep)
    for ax, metric in zip(axes.flat, metrics, strict=False):
        _bars(ax, agg, labels, metric, points)
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    n_seeds = len(sweep.get("seeds", []))
    fig.suptitle(f"{sweep.get('sweep', '')}: mean ± sd over {n_seeds} seed(s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _points(sweep: dict[str, Any]) -> dict[tuple[str, str, str], list[float]]:
    out: dict[tuple[str, str, str], list[float]] = {}
    for job in sweep.get("jobs", []):
        for run in job.get("runs", []):
            if run.get("status") != "completed":
                continue
            for m, v in run.get("metrics", {}).items():
                if isinstance(v, int | float) and math.isfinite(v):
                    out.setdefault((job["variant"], run["run"], m), []).append(float(v))
    return out


def _bars(ax: Any, agg: dict[str, Any], labels: list[str], metric: str,
          points: dict[tuple[str, str, str], list[float]]) -> None:
    width = 0.8 / max(1, len(agg))
    for k, (vname, var) in enumerate(agg.items()):
        xs, means, sds = [], [], []
        for i, label in enumerate(labels):
            s = var["runs"].get(label, {}).get("metrics", {}).get(metric)
            if s is None or s["mean"] is None:
                continue
            x = i - 0.4 + width * (k + 0.5)
            xs.append(x)
            means.append(s["mean"])
            sds.append(s["sd"] or 0.0)
            dots = points.get((vname, label, metric), [])
            ax.plot([x] * len(dots), dots, ".", color="k", ms=2, alpha=0.4)
        ax.bar(xs, means, width=width * 0.9, yerr=sds, capsize=3, alpha=0.75,
               label=vname if len(agg) > 1 else None)
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=7)
    ax.set_title(metric, fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    if len(agg) > 1:
        ax.legend(fontsize=6)
