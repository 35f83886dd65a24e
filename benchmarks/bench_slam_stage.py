"""CPU time of the SLAM stage alone (``SlamStage.feed`` + ``finish``: runner, associator, EKF,
the output MCAP), over the decoded messages of a field log captured once.

    .venv/bin/python benchmarks/bench_slam_stage.py --capture FIELD.mcap MSGS.pkl
    .venv/bin/python benchmarks/bench_slam_stage.py MSGS.pkl [--methods lsda,nn] [--repeat N]
        [--out DIR]

``--capture`` runs ``hil replay``'s stages over the log once (``replay_runs`` with a tap) and
pickles every message they give the SLAM stage, with the log's true trajectory. The measured run
then feeds those messages to one :class:`hil.pipeline.slam_stage.SlamStage` per method, built as
``replay_runs`` builds them (same options, recorder settings and BLAS limit), so its output is the
``hil replay`` output of the log, and prints one JSON line: the CPU seconds of the feed loop and
``finish`` (best of ``--repeat`` in this process) and the stage's own split (``association``,
``ekf``, ``convert``, ``write``) of the best pass. ``--out DIR`` keeps each method's MCAP of the
last pass as ``DIR/slam_<method>.mcap`` (for ``benchmarks/compare_outputs.py``). The
decoded stages (JPEG, perception) are not part of the figures; the machine's speed moves, so
compare trees by alternating runs (best of each side).
"""

from __future__ import annotations

import json
import pickle
import sys
import tempfile
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench import parser  # noqa: E402


@dataclass(frozen=True)
class _Protobuf:
    full_name: str
    data: bytes

    def restore(self) -> Any:
        from logs.reader import protobuf_class

        return protobuf_class(self.full_name, b"").FromString(self.data)


def load(path: Path) -> dict[str, Any]:
    with path.open("rb") as f:
        data = pickle.load(f)
    data["messages"] = [replace(d, message=d.message.restore())
                        if isinstance(d.message, _Protobuf) else d for d in data["messages"]]
    return data


def capture(log: Path, out: Path) -> None:
    from hil.commands.replay import replay_runs
    from hil.stream import StreamCounts, read_truth

    messages: list[Any] = []
    with tempfile.TemporaryDirectory() as tmp:
        replay_runs(log, [("lsda", Path(tmp) / "slam.mcap")], tap=messages.append)
    truth = read_truth(log, StreamCounts())
    from google.protobuf.message import Message

    # protobuf messages by their type's name and bytes (foxglove's classes do not pickle)
    kept = [replace(d, message=_Protobuf(d.message.DESCRIPTOR.full_name,
                                         d.message.SerializeToString()))
            if isinstance(d.message, Message) else d for d in messages]
    with out.open("wb") as f:
        pickle.dump({"log": log.name, "messages": kept, "truth": truth}, f,
                    protocol=pickle.HIGHEST_PROTOCOL)
    print(f"{len(messages)} messages of {log} to {out}")


def one_pass(data: dict[str, Any], methods: list[str], out_dir: Path) -> dict[str, Any]:
    """The SLAM stages of ``replay_runs`` (default options) over the captured messages."""
    from threadpoolctl import threadpool_limits

    from hil.commands.replay import OUT_COMPRESSION_LEVEL
    from hil.pipeline.slam_stage import SlamOptions, SlamStage
    from hil.stream import StreamCounts
    from logs import Recorder

    base = SlamOptions()
    stages: list[SlamStage] = []
    with threadpool_limits(limits=1, user_api="blas"), ExitStack() as files:
        for da in methods:
            rec = files.enter_context(Recorder(
                out_dir / f"slam_{da}.mcap", overwrite=True, mode="offline",
                compression_level=OUT_COMPRESSION_LEVEL,
                metadata={"source": data["log"], "method": da}))
            stages.append(SlamStage(rec, replace(base, da=da), truth=data["truth"],
                                    counts=StreamCounts()))
        c0 = time.process_time()
        for d in data["messages"]:
            for st in stages:
                st.feed(d)
        for st in stages:
            st.finish()
        cpu = time.process_time() - c0
    decisions = [len(st.runner.decisions) if st.runner is not None else 0 for st in stages]
    return {"cpu_s": cpu, "decisions": decisions,
            "stages": [{k: round(v, 4) for k, v in sorted(st.cpu_s.items())} for st in stages]}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--capture":
        capture(Path(sys.argv[2]), Path(sys.argv[3]))
        return
    p = parser(__doc__, repeat=3)
    p.add_argument("messages", type=Path, help="a pickle written by --capture")
    p.add_argument("--methods", default="lsda", help="comma-separated (default lsda)")
    p.add_argument("--out", type=Path, default=None, help="keep the outputs in this folder")
    args = p.parse_args()
    import cv2

    cv2.setNumThreads(1)
    data = load(args.messages)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.out if args.out is not None else Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        runs = [one_pass(data, methods, out_dir) for _ in range(args.repeat)]
    best = min(runs, key=lambda r: r["cpu_s"])
    best["all_cpu_s"] = [round(r["cpu_s"], 3) for r in runs]
    best["methods"] = methods
    print(json.dumps(best))


if __name__ == "__main__":
    main()
