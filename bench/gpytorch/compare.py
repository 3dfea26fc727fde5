"""Peer comparison: envdrift's `train` against the paper's own GPyTorch model on the same split
of the same file. Run by hand (never in CI); see README.md beside this file.

    python compare.py --envdrift ../../target/release/envdrift --data pendulum-train.jsonl \
        --prod pendulum-prod.jsonl --monitor action --epochs 100 --out results/pendulum-action.json

GPyTorch side, as the paper's notebooks: ApproximateGP with an IndependentMultitaskVariationalStrategy
over a batched VariationalStrategy (learned inducing locations), CholeskyVariationalDistribution,
ScaleKernel(RBFKernel(ARD)), ConstantMean, one GP and one noise per output, 100 inducing points at
k-means centres of the standardised inputs, Adam lr 0.05, minibatch 800, VariationalELBO, float32,
torch.set_num_threads(2). Epochs are capped (the paper: up to 3000) and stated in the output.
"""
import argparse
import csv
import json
import os
import resource
import subprocess
import tempfile
import time

import numpy as np


def load(path, monitor, lunar):
    obs, act, nxt = [], [], []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            r = json.loads(line)
            obs.append(r["obs"])
            act.append(r["action"])
            nxt.append(r["next_obs"])
    obs, act, nxt = (np.asarray(v, dtype=np.float64) for v in (obs, act, nxt))
    if lunar:  # the paper's LunarLander label cleaning, as envdrift's LabelTransform
        act = act.copy()
        a0 = act[:, 0]
        a0[a0 < 0] = -1e-5
        a1 = act[:, 1]
        a1[(a1 > -0.5) & (a1 < 0.5)] = 0.0
    if monitor == "action":
        return np.concatenate([obs, nxt - obs], axis=1), act
    return np.concatenate([obs, act], axis=1), nxt - obs


def gpytorch_fit(x_train, y_train, epochs, seed, inducing, x_test=None, y_test=None, threads=2,
                 on_checkpoint=None, checkpoint_every=250):
    import gpytorch
    import torch
    from sklearn.cluster import KMeans

    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    mean = x_train.mean(0)
    std = x_train.std(0, ddof=1)
    xs = (x_train - mean) / std
    p = y_train.shape[1]
    t0 = time.perf_counter()
    centres = KMeans(n_clusters=inducing, random_state=seed, n_init=1).fit(xs).cluster_centers_
    t_kmeans = time.perf_counter() - t0
    X = torch.tensor(xs, dtype=torch.float32)
    Y = torch.tensor(y_train, dtype=torch.float32)
    Z = torch.tensor(centres, dtype=torch.float32).unsqueeze(0).repeat(p, 1, 1)
    d = X.shape[1]

    class Model(gpytorch.models.ApproximateGP):
        def __init__(self):
            q = gpytorch.variational.CholeskyVariationalDistribution(
                inducing, batch_shape=torch.Size([p]))
            strategy = gpytorch.variational.IndependentMultitaskVariationalStrategy(
                gpytorch.variational.VariationalStrategy(
                    self, Z, q, learn_inducing_locations=True),
                num_tasks=p)
            super().__init__(strategy)
            self.mean_module = gpytorch.means.ConstantMean(batch_shape=torch.Size([p]))
            self.covar_module = gpytorch.kernels.ScaleKernel(
                gpytorch.kernels.RBFKernel(ard_num_dims=d, batch_shape=torch.Size([p])),
                batch_shape=torch.Size([p]))

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(x), self.covar_module(x))

    model = Model()
    likelihood = gpytorch.likelihoods.MultitaskGaussianLikelihood(
        num_tasks=p, has_global_noise=False)
    model.train()
    likelihood.train()
    opt = torch.optim.Adam(
        [{"params": model.parameters()}, {"params": likelihood.parameters()}], lr=0.05)
    mll = gpytorch.mlls.VariationalELBO(likelihood, model, num_data=X.shape[0])
    loader = torch.utils.data.DataLoader(
        torch.utils.data.TensorDataset(X, Y), batch_size=800, shuffle=True,
        generator=torch.Generator().manual_seed(seed))
    def predict(x):
        with torch.no_grad():
            xt = torch.tensor((x - mean) / std, dtype=torch.float32)
            out = []
            for i in range(0, xt.shape[0], 4000):
                out.append(model(xt[i:i + 4000]).mean.numpy())
            return np.concatenate(out).astype(np.float64).reshape(-1, p)

    curve = []
    t_train = 0.0
    cpu_train = 0.0
    for epoch in range(1, epochs + 1):
        t0 = time.perf_counter()
        c0 = time.process_time()
        for xb, yb in loader:
            opt.zero_grad()
            loss = -mll(model(xb), yb)
            loss.backward()
            opt.step()
        t_train += time.perf_counter() - t0
        cpu_train += time.process_time() - c0
        if x_test is not None and (epoch & (epoch - 1) == 0 or epoch % checkpoint_every == 0
                                   or epoch == epochs):
            model.eval()
            mse = ((predict(x_test) - y_test) ** 2).mean(0).tolist()
            curve.append({"epoch": epoch, "train_s": t_train, "cpu_s": cpu_train,
                          "heldout_mse": mse})
            if on_checkpoint is not None:
                on_checkpoint(curve)
            model.train()
    model.eval()
    likelihood.eval()

    noise = likelihood.task_noises.detach().numpy().tolist()
    return predict, {"kmeans_s": t_kmeans, "train_s": t_train, "cpu_s": cpu_train, "noise": noise,
                    "curve": curve}


DRIFT_AT = 3000  # record.py --drift-at of the production files


def auc(undrifted, drifted):
    """P(score of a drifted step > score of an undrifted one), ties counted half: the paper's
    ablation metric (its AUC of the normalised MSE, undrifted vs drifted steps)."""
    a, b = np.asarray(undrifted), np.asarray(drifted)
    both = np.concatenate([a, b])
    order = np.argsort(both, kind="mergesort")
    ranks = np.empty(len(both))
    sorted_vals = both[order]
    i = 0
    while i < len(both):  # average ranks over ties
        j = i
        while j + 1 < len(both) and sorted_vals[j + 1] == sorted_vals[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[len(a):].sum() - len(b) * (len(b) + 1) / 2) / (len(a) * len(b)))


def correlations(result):
    """Pearson and Spearman correlation of the two models' per-step production scores, and
    each model's drift AUC, once both sides have run (they may run separately, see --only)."""
    for side in ("envdrift", "gpytorch"):
        sc = result.get(side, {}).get("prod_scores")
        if sc is not None and len(sc) > DRIFT_AT:
            result[side]["prod_auc"] = auc(sc[:DRIFT_AT], sc[DRIFT_AT:])
    a = result.get("envdrift", {}).get("prod_scores")
    b = result.get("gpytorch", {}).get("prod_scores")
    if a is None or b is None or len(a) != len(b):
        return
    a, b = np.asarray(a), np.asarray(b)
    result["prod_score_pearson"] = float(np.corrcoef(a, b)[0, 1])
    result["prod_score_spearman"] = float(np.corrcoef(np.argsort(np.argsort(a)),
                                                      np.argsort(np.argsort(b)))[0, 1])
    result["prod_steps"] = int(len(a))


def save(path, result):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f, indent=2)
    os.replace(tmp, path)


def run_envdrift(args, lunar, xp_len):
    with tempfile.TemporaryDirectory() as tmp:
        model_path = os.path.join(tmp, "m.envdrift")
        cmd = [args.envdrift, "train", "--data", args.data, "--monitor", args.monitor,
               "--out", model_path, "--inducing", str(args.inducing), "--seed", str(args.seed),
               "--threads", str(args.threads), "--json", "--quiet"] + args.envdrift_arg
        if lunar:
            cmd += ["--label-transform", "lunar-lander"]
        if args.max_iters is not None:
            cmd += ["--max-iters", str(args.max_iters)]
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ours = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
        ours_wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ours_cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        scores_path = os.path.join(tmp, "scores.csv")
        subprocess.run([args.envdrift, "replay", "--model", model_path, "--data", args.prod,
                        "--detector", "page-hinkley", "--scores", scores_path],
                       check=True, capture_output=True)
        with open(scores_path) as f:
            ours_scores = [float(r["raw"]) for r in csv.DictReader(f)]
    assert len(ours_scores) == xp_len, "replay scored a different number of steps"
    return {"wall_s": ours_wall, "cpu_s": ours_cpu, "train_s": ours["seconds"],
            "command": " ".join(cmd[1:]).replace(model_path, "MODEL"),
            "heldout_mse": [o["heldout_mse"] for o in ours["outputs"]],
            "iterations": [o["iterations"] for o in ours["outputs"]],
            "stop": [o["stop"] for o in ours["outputs"]],
            "objective": [o.get("objective") for o in ours["outputs"]],
            "grad_norm": [o.get("grad_norm") for o in ours["outputs"]],
            "convergence": ours.get("convergence"),
            "noise": [o["noise"] for o in ours["outputs"]],
            "prod_scores": ours_scores}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envdrift", default=None, help="path to a release envdrift binary")
    ap.add_argument("--data", required=True)
    ap.add_argument("--prod", required=True, help="production file for the score correlation")
    ap.add_argument("--monitor", choices=["action", "state"], required=True)
    ap.add_argument("--label-transform", choices=["lunar-lander"])
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--inducing", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-iters", type=int, default=None,
                    help="envdrift's L-BFGS cap per output (default: envdrift's own)")
    ap.add_argument("--envdrift-arg", action="append", default=[],
                    help="one more argument for envdrift train (repeatable)")
    ap.add_argument("--only", choices=["both", "envdrift", "gpytorch"], default="both",
                    help="run one side and merge it into an existing --out")
    ap.add_argument("--checkpoint-every", type=int, default=250,
                    help="GPyTorch: held-out MSE and a partial --out every N epochs (and at powers of 2)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    if args.only != "gpytorch" and not args.envdrift:
        ap.error("--envdrift is required unless --only gpytorch")
    lunar = args.label_transform == "lunar-lander"
    x, y = load(args.data, args.monitor, lunar)
    n = x.shape[0]
    n_train = n - n // 5
    xtr, ytr, xte, yte = x[:n_train], y[:n_train], x[n_train:], y[n_train:]

    xp, yp = load(args.prod, args.monitor, lunar)
    result = {}
    if args.only != "both" and os.path.exists(args.out):
        result = json.load(open(args.out))  # the other side's earlier run
    result.update({"data": os.path.basename(args.data), "monitor": args.monitor, "rows": n,
                   "train_rows": n_train, "inducing": args.inducing})
    if args.only in ("both", "envdrift"):
        result["envdrift"] = run_envdrift(args, lunar, len(xp))
        result["max_iters"] = args.max_iters
        correlations(result)
        save(args.out, result)
    if args.only in ("both", "gpytorch"):
        g = {"epochs": args.epochs, "threads": args.threads, "complete": False}
        result["gpytorch"] = g

        def checkpoint(curve):
            g["curve"] = curve
            g["epochs_done"] = curve[-1]["epoch"]
            save(args.out, result)

        predict, info = gpytorch_fit(xtr, ytr, args.epochs, args.seed, args.inducing, xte, yte,
                                     threads=args.threads, on_checkpoint=checkpoint,
                                     checkpoint_every=args.checkpoint_every)
        g.update({"complete": True, "kmeans_s": info["kmeans_s"], "train_s": info["train_s"],
                  "cpu_s": info["cpu_s"], "train_s_per_epoch": info["train_s"] / max(args.epochs, 1),
                  "cpu_s_per_epoch": info["cpu_s"] / max(args.epochs, 1),
                  "heldout_mse": ((predict(xte) - yte) ** 2).mean(0).tolist(),
                  "noise": info["noise"], "curve": info["curve"],
                  "prod_scores": ((predict(xp) - yp) ** 2).mean(1).tolist()})
        correlations(result)
        save(args.out, result)
    summary = {k: v for k, v in result.items() if k not in ("envdrift", "gpytorch")}
    for side in ("envdrift", "gpytorch"):
        if side in result:
            summary[side] = {k: v for k, v in result[side].items()
                             if k not in ("prod_scores", "curve")}
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
