"""Fuzzing the firmware's protocol path with libFuzzer (`host fuzz`): build, seed corpus, run, report.

The target is firmware/src/fuzz/fuzz_protocol.cpp, compiled with clang, ASan and UBSan, with the project's
warning flags from platformio.ini. The seed corpus is made here from the protocol definition (a valid frame of
every host-to-firmware message, and a few streams of them), so it follows the protocol when it changes; the
corpus libFuzzer grows from it is kept in firmware/fuzz/corpus/.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from host import limits
from host.protocol import framing
from host.protocol import messages as pm
from host.firmware.pio import ROOT, checkout

TARGET = ROOT / "firmware" / "src" / "fuzz" / "fuzz_protocol.cpp"
CORPUS = ROOT / "firmware" / "fuzz" / "corpus"
SANITIZE = ["-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined"]


class FuzzError(RuntimeError):
    pass


@dataclass
class FuzzResult:
    runs: int
    seconds: float
    crashed: bool
    corpus_files: int
    output_tail: str


def clang_missing() -> str | None:
    if shutil.which("clang++") is None:
        return "clang++ not found: install Debian's clang (tools/setup.sh does)"
    return None


def build(out_dir: Path | None = None) -> Path:
    checkout()  # the fuzz target is built from the firmware's sources
    missing = clang_missing()
    if missing:
        raise FuzzError(missing)
    from host.firmware.xbuild import _flags, _get, project_config

    common = [f for f in _flags(_get(project_config(), "env", "build_flags"))
              if not f.startswith("-O") and not f.startswith("-I")]
    out = Path(out_dir) if out_dir else ROOT / ".pio" / "fuzz"
    out.mkdir(parents=True, exist_ok=True)
    exe = out / "fuzz_protocol"
    sources = [TARGET, *sorted((ROOT / "firmware" / "lib" / "core").glob("*.cpp"))]
    if exe.exists() and all(s.stat().st_mtime < exe.stat().st_mtime for s in
                            [*sources, *(ROOT / "firmware" / "lib" / "core").rglob("*.h"),
                             ROOT / "models" / "lstm32-weights" / "default_weights.h"]):
        return exe
    # LSTM-32 weights: the protocol path is the same, and a quarter of the LSTM-64 step buys more executions
    weights = ROOT / "models" / "lstm32-weights" / "default_weights.h"
    cmd = ["clang++", *common, "-g", "-O2", *SANITIZE, f"-I{ROOT / 'firmware' / 'lib' / 'core'}",
           f"-I{ROOT / 'firmware' / 'weights'}", f'-DTC_DEFAULT_WEIGHTS_HEADER="{weights}"',
           *map(str, sources), "-o", str(exe)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise FuzzError("building the fuzz target failed\n" + r.stderr.strip())
    return exe


def seed_inputs() -> dict[str, bytes]:
    """name -> input: byte 0 link speed, byte 1 sensor level, then frames (see fuzz_protocol.cpp)."""
    messages = {
        "hello": pm.Hello(),
        "set_mode_compliant": pm.SetMode(mode=int(pm.Mode.COMPLIANT)),
        "set_mode_collect": pm.SetMode(mode=int(pm.Mode.COLLECT)),
        "clear_fault": pm.ClearFault(),
        "tare": pm.Tare(log2_samples=4),
        "upload_begin": pm.UploadBegin(size=64, crc32=0),
        "upload_chunk": pm.UploadChunk(offset=0, data=bytes(range(40))),
        "upload_commit": pm.UploadCommit(),
        "upload_activate": pm.UploadActivate(),
    }
    import numpy as np

    from host.protocol.commands import params_message

    messages["set_params"] = params_message(1000, np.full(3, limits.HOME_NM / 1e6))
    messages["setpoints"] = pm.Setpoints(first_tick=0, q_nm=np.full(6, limits.HOME_NM, "<i4").tobytes())
    messages["inject"] = pm.Inject(first_tick=0, adc_q4=np.full(6, 1000 * 16, "<u2").tobytes())
    seeds = {}
    for k, (name, m) in enumerate(sorted(messages.items())):
        seeds[f"seed-{name}"] = bytes([k % 64, 100]) + framing.encode(m.ID, k, m.pack())
    stream = b"".join(framing.encode(m.ID, k, m.pack()) for k, m in enumerate(messages.values()))
    seeds["seed-all-slow"] = bytes([0, 100]) + stream
    seeds["seed-all-fast"] = bytes([63, 100]) + stream
    return seeds


def write_seeds(corpus: Path = CORPUS) -> int:
    corpus.mkdir(parents=True, exist_ok=True)
    for name, data in seed_inputs().items():
        (corpus / name).write_bytes(data)
    return len(seed_inputs())


def run(runs: int | None = None, seconds: int | None = None, corpus: Path = CORPUS, workdir: Path | None = None,
        grow_corpus: bool = True) -> FuzzResult:
    """Fuzz until `runs` executions or `seconds`; new interesting inputs go into `corpus` when grow_corpus."""
    exe = build()
    write_seeds(corpus)
    work = Path(workdir) if workdir else ROOT / ".pio" / "fuzz" / "work"
    work.mkdir(parents=True, exist_ok=True)
    # no RSS limit: started from a large process (pytest with torch), a child's peak-RSS figure begins at the
    # parent's, so libFuzzer would report out-of-memory at once; a malloc limit still catches runaway allocation
    args = [str(exe), f"-artifact_prefix={work}/", "-max_len=512", "-print_final_stats=1", "-rss_limit_mb=0",
            "-malloc_limit_mb=512"]
    if runs is not None:
        args.append(f"-runs={runs}")
    if seconds is not None:
        args.append(f"-max_total_time={seconds}")
    if grow_corpus:
        args.append(str(corpus))
    else:  # read the corpus, write nothing back
        scratch = work / "scratch"
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir()
        args += [str(scratch), str(corpus)]
    r = subprocess.run(args, capture_output=True, text=True, cwd=work)
    text = r.stdout + r.stderr
    done = re.search(r"Done (\d+) runs in (\d+) second", text)
    stat_runs = re.search(r"stat::number_of_executed_units:\s*(\d+)", text)
    n = int(done.group(1)) if done else int(stat_runs.group(1)) if stat_runs else 0
    secs = float(done.group(2)) if done else float("nan")
    crashed = r.returncode != 0 or "ERROR: libFuzzer" in text or "SUMMARY: " in text
    tail = "\n".join(text.strip().splitlines()[-25:])
    return FuzzResult(n, secs, crashed, len(list(corpus.iterdir())), tail)
