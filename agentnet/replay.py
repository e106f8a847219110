"""`agentnet replay DIR`: the games of a recorded run, rebuilt from its rosbag2 alone (agentnet/record.py).

read_bag() gives back what the bag holds: each game's trajectory (from /<team>/world), captures and breaches
(from /<team>/events), and every agent's records (messages, inbox codes, link decisions) and reports.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from agentnet.record import typestore

_STATUS = re.compile(r"tick (\d+) game (\d+) index (\d+) step (\d+)( final)?")
_RECORD = re.compile(r"decision \(record (\d+) of (.*)\)")


class BagError(ValueError):
    """A folder that is not a readable agentnet bag."""


def bags_in(path: Path) -> list[Path]:
    """`path` if it is a bag, else the bags directly inside it (a recorded sweep), in name order."""
    path = Path(path)
    if (path / "metadata.yaml").is_file():
        return [path]
    found = sorted(p for p in path.iterdir() if (p / "metadata.yaml").is_file()) if path.is_dir() else []
    if not found:
        raise BagError(f"{path} is not a recorded run: no metadata.yaml in it or in a folder inside it "
                       f"(record one with `agentnet launch SCENARIO --record {path}`)")
    return found


def read_bag(path: Path) -> dict:
    """Everything the bag holds, deserialized: {"team", "scenario", "manifest", "games": [{game, index, captures,
    breaches, steps, expert, traj}], "ticks", "events", "agents": {id: {"records": [...], "reports": [...]}},
    "actions": {stamp: int8 per agent id}, "link_stats": [...], "messages", "types"}."""
    ts = typestore()
    try:
        reader = Reader(Path(path))
        reader.open()
    except Exception as e:  # rosbags raises its own errors, and OSError
        raise BagError(f"{path}: cannot open the bag ({type(e).__name__}: {e})") from None
    frames: dict[int, list] = defaultdict(list)  # game -> [(tick, final, phi, d_alive, p, i_alive)]
    out: dict = {"events": [], "agents": defaultdict(lambda: {"records": [], "reports": []}),
                 "actions": {}, "link_stats": [], "messages": 0, "types": {}, "scenario": None,
                 "manifest": None, "team": None}
    parts_at: dict = defaultdict(dict)  # (agent, stamp) -> {"msg": ..., "inbox": ...}
    try:
        for conn, stamp, raw in reader.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            out["messages"] += 1
            out["types"][conn.topic] = conn.msgtype
            parts = conn.topic.strip("/").split("/")
            out["team"] = parts[0]
            tail = "/".join(parts[1:])
            if tail == "world":
                _frame(msg, frames)
            elif tail == "events":
                out["events"].append(json.loads(msg.data))
            elif tail in ("scenario", "model/manifest"):
                out[tail.split("/")[-1]] = json.loads(msg.data)
            elif tail == "actions":
                out["actions"][stamp] = np.asarray(msg.data, np.int8)
            elif tail == "link_stats":
                out["link_stats"].append({kv.key: kv.value for kv in msg.status[0].values} | {"stamp": stamp})
            elif parts[1].startswith("agent_"):
                i = int(parts[1][6:])
                what = parts[2]
                if what == "report":
                    out["agents"][i]["reports"].append(json.loads(msg.data))
                elif what == "link_decisions":  # one per record, in the order they came
                    out["agents"][i]["records"].append({**_record(stamp, msg), "agent": i})
                else:
                    parts_at[i, stamp][what] = msg
    finally:
        reader.close()
    for a in out["agents"].values():  # an action's message and inbox share its record's stamp (a report has none)
        seen = set()
        for rec in a["records"]:
            if rec["stamp"] not in seen:
                seen.add(rec["stamp"])
                parts = parts_at.get((rec["agent"], rec["stamp"]), {})
                if "msg" in parts:
                    rec["message"] = bytes(np.asarray(parts["msg"].data, np.uint8))
                if "inbox" in parts:
                    rec["inbox"] = np.asarray(parts["inbox"].data, np.int8)
    out["games"] = _games(frames, out["events"])
    out["ticks"] = sorted(t for fs in frames.values() for t, final, *_ in fs if not final)
    out["agents"] = dict(out["agents"])
    return out


def _frame(msg, frames: dict) -> None:
    status = next(m for m in msg.markers if m.ns == "status")
    m = _STATUS.fullmatch(status.text.rstrip())
    if m is None:
        raise BagError(f"a world message's status reads {status.text!r}")
    tick, game, final = int(m[1]), int(m[2]), m[5] is not None
    d = sorted((k.id, k) for k in msg.markers if k.ns == "defenders")
    i = sorted((k.id, k) for k in msg.markers if k.ns == "intruders")
    phi = np.array([np.arctan2(k.pose.position.y, k.pose.position.x) for _, k in d])
    p = np.array([[k.pose.position.x, k.pose.position.y] for _, k in i]).reshape(-1, 2)
    frames[game].append((tick, final, phi, np.array([k.action == k.ADD for _, k in d]), p,
                         np.array([k.action == k.ADD for _, k in i], bool)))


def _record(stamp: int, m) -> dict:
    """One record of an agent, from its link_decisions message (msg and inbox are added after)."""
    label = _RECORD.fullmatch(m.layout.dim[0].label)
    if label is None:
        raise BagError(f"a link_decisions message's label reads {m.layout.dim[0].label!r}")
    return {"stamp": stamp, "seq": int(label[1]), "process": label[2], "message": b"",
            "inbox": np.zeros(0, np.int8), "decisions": np.asarray(m.data, np.int64).reshape(-1, 5)}


def _games(frames: dict, events: list[dict]) -> list[dict]:
    starts = {e["game"]: e for e in events if e.get("event") == "game_start"}
    ends = {e["game"]: e for e in events if e.get("event") == "game_end"}
    expert = {}
    for e in events:
        if e.get("event") == "run_end":
            expert = {g["index"]: g.get("expert") for g in e["per_game"]}
    games = []
    for g in sorted(frames):
        fs = sorted(frames[g], key=lambda f: (f[0], f[1]))
        stack = {k: np.stack([f[j] for f in fs]) for j, k in enumerate(("phi", "d_alive", "p", "i_alive"), 2)}
        stack["phi"] = np.unwrap(stack["phi"], axis=0)
        evs = [e for e in events if e.get("game") == g]
        index = starts.get(g, {}).get("index", ends.get(g, {}).get("index"))
        games.append({
            "game": g, "index": index,
            "captures": sum(e["count"] for e in evs if e.get("event") == "capture"),
            "breaches": sum(e["count"] for e in evs if e.get("event") == "breach"),
            "steps": sum(1 for f in fs if not f[1]), "complete": g in ends and fs[-1][1],
            "expert": expert.get(index), "traj": stack,
        })
    return games


def as_traj(game: dict) -> dict:
    """One game's frames in sim.rollout's trajectory layout (T+1, 1, ...), for sim.plot.plot_game."""
    return {k: v[:, None] for k, v in game["traj"].items()}


def picture(bags: list[tuple[str, dict]], path: Path, game: int = 0) -> Path:
    """Game `game` of each bag, side by side (as `agentnet demo` draws its two runs)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from agentnet.demo import shown
    from sim.plot import plot_game

    fig = Figure(figsize=(6 * len(bags), 6.6))
    FigureCanvasAgg(fig)
    for k, (name, b) in enumerate(bags):
        g = next((x for x in b["games"] if x["game"] == game), None)
        if g is None:
            raise BagError(f"{name} holds games {[x['game'] for x in b['games']]}, not game {game}")
        n = g["traj"]["phi"].shape[1]
        title = (f"{name}: game {g['index']}, {n} vs {g['traj']['p'].shape[1]}: team {g['captures']}"
                 + (f", expert {g['expert']}" if g["expert"] is not None else "")
                 + ("" if g["complete"] else " (cut short)"))
        plot_game(as_traj(g), game=0, ax=fig.add_subplot(1, len(bags), k + 1), title=title)
    model = ((bags[0][1].get("scenario") or {}).get("scenario") or {}).get("model") or ""
    fig.suptitle(f"agentnet replay{': ' + shown(model) if model else ''}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    return path
