#!/usr/bin/env python3
"""Late joiners of terraspec's TRANSIENT_LOCAL GridMap (docs/ros2.md): joins
/terraspec/grid_map eight times with Zenoh's advanced subscriber and a history of 1 (as
rmw_zenoh's TRANSIENT_LOCAL subscriptions do) and prints, per join, how long the first
GridMap took and whether a live one had come by then (`next_live_ms` null: it had not, so
the first came from the publisher's cache). Run beside `terraspec demo --ros2`.
"""
import json
import os
import sys
import threading
import time

import zenoh
import zenoh.ext

conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", '["tcp/127.0.0.1:7447"]')
conf.insert_json5("listen/endpoints", "[]")
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("timestamping/enabled", "true")
session = zenoh.open(conf)
key = "0/terraspec/grid_map/**"
live: list[float] = []
plain = session.declare_subscriber(key, lambda sample: live.append(time.monotonic()))
time.sleep(3)
results = []
for _ in range(8):
    time.sleep(1.37)
    first: list[float] = []
    arrived = threading.Event()

    def on_first(sample: zenoh.Sample, first: list[float] = first, arrived: threading.Event = arrived) -> None:
        if not first:
            first.append(time.monotonic())
            arrived.set()

    joined = time.monotonic()
    history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
    sub = zenoh.ext.declare_advanced_subscriber(session, key, on_first, history=history)
    arrived.wait(2.0)
    later = [t for t in live if t > joined]
    results.append(
        {
            "history_first_ms": round((first[0] - joined) * 1000, 1) if first else None,
            "next_live_ms": round((later[0] - joined) * 1000, 1) if later else None,
        }
    )
    sub.undeclare()
gaps = [round((b - a) * 1000) for a, b in zip(live, live[1:], strict=False)]
print(json.dumps({"late_joins": results, "live_gap_ms_min": min(gaps) if gaps else None}))
sys.stdout.flush()
os._exit(0)
