"""The simulator of a namespace test, with cable cuts on schedule (run inside the simulator's namespace).

    python tests/netns_sim.py SPEC.json

SPEC: {"team", "n", "games", "seed", "zenoh": {connect, config_file, mode, multicast}, "out",
"cuts": [{"game", "step", "hub", "port", "ids", "away_steps"}]}. At (game, step) the hook takes the
bridge port down (`ip -n HUB`: the hub namespace, reachable from here) and plays on; at the first step
whose start finds `ids` gone from the simulator's liveliness view (the detection: its step and time) it plays
`away_steps` more steps, then mends the port and waits, within that step, until they are back and heard by
every teammate. Steps, not seconds, decide when: the same outcome on a busy machine as on an idle one. The
report gets `cuts`: per cut, the detection step, and the detection and return times in seconds (for the log).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from agentnet.simulator import SimConfig, SimService
from agentnet.zconf import ZenohOptions, open_session


class Cuts:
    def __init__(self, cuts: list[dict]):
        self.todo = {(c["game"], c["step"]): c for c in cuts}
        self.live: list[dict] = []  # cut, not mended yet
        self.done: list[dict] = []

    def __call__(self, svc: SimService, game: int, step: int) -> None:
        for c in list(self.live):
            if "mend_at" not in c:
                with svc.cv:  # the leaves are applied to svc.alive under this lock, as they are logged
                    gone = not set(c["ids"]) & svc.alive
                if gone:
                    c["detect_s"] = round(time.monotonic() - c["t_cut"], 3)
                    c["detect_step"] = step
                    c["mend_at"] = (game, step + c["away_steps"])
            if c.get("mend_at") == (game, step) or game != c["game"]:  # its time, or its game is over
                self.live.remove(c)
                self.mend(svc, c)
        c = self.todo.pop((game, step), None)
        if c is not None:
            self.cut(svc, c)

    def cut(self, svc: SimService, c: dict) -> None:
        """Pull the cable and play on; the steps after note when the simulator has seen the ids leave."""
        c["t_cut"] = time.monotonic()
        subprocess.run(["ip", "-n", c["hub"], "link", "set", c["port"], "down"], check=True)
        self.live.append(c)

    def mend(self, svc: SimService, c: dict) -> None:
        t0 = time.monotonic()
        subprocess.run(["ip", "-n", c["hub"], "link", "set", c["port"], "up"], check=True)
        c["ready"] = svc.wait_ready(set(c["ids"]), 120)
        c["return_s"] = round(time.monotonic() - t0, 3)
        c["outage_s"] = round(time.monotonic() - c.pop("t_cut"), 3)
        self.done.append(c)


def main(spec_path: str) -> int:
    spec = json.loads(open(spec_path).read())
    cfg = SimConfig(team=spec["team"], n=spec["n"], games=spec["games"], seed=spec["seed"], start_timeout_s=90,
                    record=True)
    cuts = Cuts(spec.get("cuts", []))
    with open_session(ZenohOptions(**spec["zenoh"])) as z:
        res = SimService(z, cfg, on_step=cuts).run()
    res["cuts"] = cuts.done
    traj = res.pop("traj")
    res["phi"] = np.asarray(traj["phi"]).tolist()  # (T+1, G, N): the defenders' angles, frame by frame
    res["d_alive"] = np.asarray(traj["d_alive"]).tolist()
    with open(spec["out"], "w") as f:
        json.dump(res, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
