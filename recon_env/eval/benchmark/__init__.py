"""Benchmark harness: policies against the analytic baseline, with tables and plots.

``run_benchmark(policies, group="uav", seeds=20, scenarios=("paper",), out=DIR)`` (and the
command ``recon-env benchmark``) runs every policy on every scenario for every seed and
reports per-episode metrics (:mod:`recon_env.eval.metrics`), their means with 95 % Student-t
confidence intervals, box plots and time series.

Fairness
    Environment b of seed s is reset with ``numpy.random.default_rng(s)`` for every policy and
    scenario, so all policies start from the same initial conditions. The built-in ``random``
    policy draws its actions from its own generator per (seed, group), seeded from s alone
    (common random numbers: the same stream in every scenario and batch).

Batching
    All seeds of one (policy, scenario) run together in one batch of B = number of seeds
    through :func:`recon_env.eval.rollout.run_policies`, the package's one episode loop; a policy
    is called once per step on the stacked ``(B * n, D)`` observations of its group. The group
    not under test flies its reference controller. The members of a set that act from the same
    rows share one batch of K x B environments (at most ``run.MAX_BATCH_ENVS``), each member's
    actor called on its own environments' rows, so each member's episodes are those of its
    batch alone, bit for bit. The wall time of an episode is the batch's wall time divided by
    its number of environments.

Observations
    Every policy acts from the observations every API returns
    (:meth:`recon_env.task.team.BatchedTeam.api_observations`): the default on-board observation
    made finite, clipped into the group's observation Box and cast to float32, as the
    PettingZoo env, the Gymnasium views and the SB3 VecEnv give it to a learner. (Only the
    environments' autopilots, which are the ``analytic`` policy, act from the unclipped
    float64 observation.)

Returns
    ``return_ugv`` / ``return_uav``: the episode return under the benchmark's reward, summed
    over the steps and averaged over the group's agents, for both groups (also the group on
    its reference controller); empty (n/a) for a group the reward does not pay.

Policies (``--policies`` entries, comma-separated; ``NAME=SPEC`` names one)
    ``analytic``  the reference controllers (:mod:`recon_env.task.controllers`), flown by the
                  environment's autopilot: the episodes are :func:`recon_env.simulate`'s;
    ``zero``      all-zero actions; ``random``: uniform in the action box;
    ``pretrained`` the shipped UAV policy ``uav-ppo`` (``baselines/pretrained/uav-ppo``;
                  ``NAME``: the policy folder ``baselines/pretrained/NAME``;
                  ``pretrained:NAME`` whatever the current directory holds; a bare ``NAME``
                  that is also a policy folder here is refused, naming both);
    ``DIR``       a policy folder (``policy.json`` + ``weights.safetensors``,
                  :mod:`recon_env.policies.policy_file`; every ``training.train`` run folder is one,
                  ``python -m training.export`` makes one from older runs), read without
                  running code (``./NAME`` for one named like a shipped policy;
                  ``path:P`` takes ``P`` literally, for paths holding ``+`` or ``=``);
    ``PATH.zip``  a stable-baselines3 archive, only with ``trust_pickle=True``
                  (``--trust-pickle``): beside its run's ``config.json`` its weights are read
                  as plain tensors (and a ``vecnormalize.pkl`` with the classes of a
                  VecNormalize only); without, it is loaded once with the algorithm its
                  ``data`` names (:func:`recon_env.policies.sb3_run.load_sb3`);
    ``module:callable``  called with the keyword arguments among ``config`` and ``group``
                  that it accepts (an absolute dotted module name; ``path:`` and
                  ``pretrained:`` are prefixes, not modules); returns an object with
                  ``predict(obs) -> actions`` (or ``(actions, state)``), physical units
                  unless the object has
                  ``normalize_actions = True``, or a dict ``{group: such object}``;
    ``A+B``       for ``group="both"``: the first part that fits each group acts for it;
    ``SPEC+shield`` the UAV actor of SPEC in the safety shield (``shield`` once, last).

    **Security**: policy folders are JSON and safetensors, loaded without running code. SB3
    archives and ``vecnormalize.pkl`` are pickles, which can run arbitrary code when loaded:
    they are refused unless ``trust_pickle=True`` (``--trust-pickle``); never trust files
    from untrusted sources.

Every policy is resolved, loaded and checked against every scenario (observation and action
shapes, one probe call on a real observation) before the first episode runs; a missing file,
an unknown name or a policy of the wrong group raises :class:`BenchmarkError` with the reason.
The output folder is created and a probe file written and removed in it before the first
episode too (and the folders created are removed again if the run fails).

Modules: :mod:`~recon_env.eval.benchmark.scenarios` (the registry), :mod:`~.stats` (mean and
Student-t interval, quantiles from :func:`scipy.stats.t.ppf`), :mod:`~.metric_specs` (what is
reported), :mod:`~.policy_specs` (specs, built-in actors, learned policy files), :mod:`~.run`
(local and Ray runners), :mod:`~.report` (Markdown, CSV, JSON, figures), :mod:`~.command` (the
subcommand).
"""

from __future__ import annotations

from recon_env.eval.benchmark.command import add_parser, cli_main, command_line, parse_seeds
from recon_env.eval.benchmark.errors import BenchmarkError
from recon_env.eval.benchmark.metric_specs import (
    EPISODE_COLUMNS,
    METRICS,
    TIMING_COLUMNS,
    MetricSpec,
    episode_metrics,
    summarize_rows,
    table_metrics,
)
from recon_env.eval.benchmark.policy_specs import (
    BUILTIN_POLICIES,
    RANDOM_POLICY_STREAM,
    Actor,
    ActorPolicy,
    ResolvedPolicy,
    check_policies,
    load_learned,
    pretrained_folder,
    resolve_policy,
)
from recon_env.eval.benchmark.report import BenchmarkResult, save_plots
from recon_env.eval.benchmark.run import GROUP_CHOICES, MAX_SEEDS, resolve_seeds, run_benchmark
from recon_env.eval.benchmark.scenarios import (
    FAULT_SCENARIOS,
    LATENCY_SCENARIOS,
    SCENARIOS,
    Scenario,
    register_scenario,
    resolve_scenarios,
)
from recon_env.eval.benchmark.stats import Stat, mean_ci, t_ppf

__all__ = [
    "BUILTIN_POLICIES",
    "EPISODE_COLUMNS",
    "FAULT_SCENARIOS",
    "GROUP_CHOICES",
    "LATENCY_SCENARIOS",
    "MAX_SEEDS",
    "METRICS",
    "RANDOM_POLICY_STREAM",
    "SCENARIOS",
    "TIMING_COLUMNS",
    "Actor",
    "ActorPolicy",
    "BenchmarkError",
    "BenchmarkResult",
    "MetricSpec",
    "ResolvedPolicy",
    "Scenario",
    "Stat",
    "add_parser",
    "check_policies",
    "cli_main",
    "command_line",
    "episode_metrics",
    "load_learned",
    "mean_ci",
    "parse_seeds",
    "pretrained_folder",
    "register_scenario",
    "resolve_policy",
    "resolve_scenarios",
    "resolve_seeds",
    "run_benchmark",
    "save_plots",
    "summarize_rows",
    "t_ppf",
    "table_metrics",
]
