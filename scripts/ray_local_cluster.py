"""A multi-node Ray cluster on this machine, to try ``hydra.launcher.engine=ray`` before a real one.

Starts a head node with no CPUs (so every group runs on a worker node, as on a cluster whose
head only schedules) and ``--workers`` worker nodes of ``--cpus`` CPUs each, every node its own
raylet process; prints the address for ``hydra.launcher.ray.init.address`` and runs until
Ctrl-C or SIGTERM, then stops the nodes.

    python scripts/ray_local_cluster.py --workers 2 --cpus 1
    python -m introspective_dqn.train -m hydra/launcher=population hydra.launcher.engine=ray \\
        hydra.launcher.ray.init.address=ADDRESS seed=0,2 shaping=none,introspective
"""

import argparse
import signal
import sys


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="worker nodes (default 2)")
    ap.add_argument("--cpus", type=int, default=1, help="CPUs of each worker node (default 1)")
    args = ap.parse_args(argv)
    if args.workers < 1 or args.cpus < 1:
        ap.error("--workers and --cpus must be >= 1")
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, connect=False, head_node_args={"num_cpus": 0, "include_dashboard": False})
    for _ in range(args.workers):
        cluster.add_node(num_cpus=args.cpus)
    cluster.wait_for_nodes()
    print(f"Ray cluster: head + {args.workers} worker nodes x {args.cpus} CPU at {cluster.address}", flush=True)
    print(f"  hydra.launcher.engine=ray hydra.launcher.ray.init.address={cluster.address}", flush=True)

    def stop(signum, frame):
        cluster.shutdown()
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    while True:
        signal.pause()


if __name__ == "__main__":
    main()
