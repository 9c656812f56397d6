"""Best-of-k throughput (M points/s) of a few batched cases on 1e5 points, for interleaved
before/after comparisons: run it alternately with PYTHONPATH pointing at each tree.

    PYTHONPATH=src python benchmarks/interleaved.py
"""
import time, json, numpy as np
import deltacomp as dc
rng = np.random.default_rng(2019)
errs = dc.ErrorParams.from_vector(rng.uniform(-0.02, 0.02, 25))
R = {"paper": dc.DeltaRobot.paper(), "errors": dc.DeltaRobot.paper().with_errors(errs)}
rng = np.random.default_rng(0)
n = 100_000
r = rng.uniform(0, 150, n); phi = rng.uniform(0, 2*np.pi, n); y = rng.uniform(-540, -450, n)
P = np.stack([r*np.cos(phi), y, r*np.sin(phi)], -1)
out = {}
def best(fn, k=15):
    fn(); ts=[]
    for _ in range(k):
        t0=time.perf_counter(); fn(); ts.append(time.perf_counter()-t0)
    return n/min(ts)/1e6
for name, robot in R.items():
    th = robot.inverse(P)
    out[f"inverse {name}"] = best(lambda: robot.inverse(P))
    out[f"forward {name}"] = best(lambda: robot.forward(th))
    out[f"exact {name}"] = best(lambda: dc.position_error(robot, P, "exact"), 9)
    out[f"linear {name}"] = best(lambda: dc.position_error(robot, P, "linear"), 9)
    out[f"transfer {name}"] = best(lambda: dc.transfer_coefficients(robot, P, "linear"), 7)
    out[f"compensate {name}"] = best(lambda: dc.compensate(robot, P, "exact"), 5)
print(json.dumps(out))
