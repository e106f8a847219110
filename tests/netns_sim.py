"""The simulator of a namespace test, with cable cuts on schedule (run inside the simulator's namespace).

    python tests/netns_sim.py SPEC.json

SPEC: {"team", "n", "games", "seed", "zenoh": {connect, config_file, mode, multicast}, "out",
"cuts": [{"game", "step", "hub", "port", "ids", "away_steps"}]}. At (game, step) the hook takes the
bridge port down (`ip -n HUB`: the hub namespace, reachable from here) and plays on; once the
simulator's liveliness view has lost `ids` (the detection time) it plays `away_steps` more steps, then
mends the port and waits until they are back and heard by every teammate. The report gets `cuts`: per cut,
the detection and return times in seconds.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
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
            if "detect_s" in c and "mend_at" not in c:
                c["mend_at"] = (game, step + c["away_steps"])
            if c.get("mend_at") == (game, step) or c.get("mend_at", (game,))[0] != game:
                self.live.remove(c)
                self.mend(svc, c)
        c = self.todo.pop((game, step), None)
        if c is not None:
            self.cut(svc, c)

    def cut(self, svc: SimService, c: dict) -> None:
        """Pull the cable and play on; a thread notes when the simulator sees the ids leave."""
        c["t_cut"] = time.monotonic()
        subprocess.run(["ip", "-n", c["hub"], "link", "set", c["port"], "down"], check=True)
        self.live.append(c)
        threading.Thread(target=self._detect, args=(svc, c), daemon=True).start()

    def _detect(self, svc: SimService, c: dict) -> None:
        ids = set(c["ids"])
        with svc.cv:
            if svc.cv.wait_for(lambda: not ids & svc.alive, timeout=120):
                c["detect_s"] = round(time.monotonic() - c["t_cut"], 3)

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
