"""Wall time of one verification study on a Dask LocalCluster of 1 and of 2 worker processes
(and in-process, threads), side by side in one run: `python bench/dask_scaling.py`.

Each cluster is started and warmed up first (every worker compiles the study's rollouts on a
study of another seed), so the timed runs measure the steady state: the shards and their
scheduling. The cold time (cluster start, compilation and the first study) is printed beside.
Prints a Markdown table; with --json FILE, writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import distributed

from homtrack import study as V


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="sphere")
    ap.add_argument("--controllers", default="homtrack,lee")
    ap.add_argument("--n", type=int, default=32768)
    ap.add_argument("--shard-size", type=int, default=2048)
    ap.add_argument("--t-final", type=float, default=15.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    kw = dict(controllers=tuple(args.controllers.split(",")), speeds=(1.0,), num=args.n, shard_size=args.shard_size,
              settings=V.Settings(t_final=args.t_final), progress=False)
    rows = {}
    reference = None
    for k in [int(x) for x in args.workers.split(",")]:
        t0 = time.perf_counter()
        cluster = distributed.LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=None,
                                           env=dict(V.shards.WORKER_ENV), silence_logs=40)
        client = distributed.Client(cluster)
        try:
            # every worker compiles: at least two shards per worker, another seed
            V.study(args.system, dask=client, seed=10_000, **{**kw, "num": 2 * k * args.shard_size})
            cold = time.perf_counter() - t0
            walls = []
            for r in range(args.repeats):
                t = time.perf_counter()
                result = V.study(args.system, dask=client, seed=r, **kw)
                walls.append(time.perf_counter() - t)
                if r == 0:
                    counts = {c: cell["counts"] for c, cell in result["cells"].items()}
                    reference = reference or counts
                    assert counts == reference, "a study's counts must not depend on the cluster"
        finally:
            client.close()
            cluster.close()
        rows[f"dask local:{k}"] = {"cold_s": cold, "median_s": statistics.median(walls), "runs_s": walls}
    # in-process (one thread per CPU) for reference, warmed up the same way
    V.study(args.system, seed=10_000, **{**kw, "num": 2 * args.shard_size})
    walls = []
    for r in range(args.repeats):
        t = time.perf_counter()
        V.study(args.system, seed=r, **kw)
        walls.append(time.perf_counter() - t)
    rows[f"in-process ({os.cpu_count()} threads)"] = {"cold_s": float("nan"), "median_s": statistics.median(walls),
                                                       "runs_s": walls}
    base = next(iter(rows.values()))["median_s"]
    steps = args.n * len(kw["controllers"]) * round(args.t_final / 1e-2)
    print(f"{args.system}, {args.n} states x {len(kw['controllers'])} controllers x {round(args.t_final / 1e-2)} steps, "
          f"shards of {args.shard_size}; medians of {args.repeats}")
    print("| runner | cold start + first study (s) | median wall (s) | speed-up over the first | ns per state-step |")
    print("|---|---|---|---|---|")
    for name, row in rows.items():
        cold = "-" if row["cold_s"] != row["cold_s"] else f"{row['cold_s']:.1f}"
        print(f"| {name} | {cold} | {row['median_s']:.2f} | {base / row['median_s']:.2f}x | "
              f"{1e9 * row['median_s'] / steps:.0f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
