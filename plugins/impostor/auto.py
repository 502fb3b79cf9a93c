"""The auto render delegate (`--method auto`): the impostor delegate choosing, per
tree and frame, the form that keeps the frame within the error budget.

Per instance and frame (method/auto.py): an impostor at an LOD step, or the
volume (the reference kernel), as the fitted error model predicts the frame's
mean FLIP against the reference; always the blend mode. Its settings are the
impostor delegate's (the mode always blend), and the budget (`--error-budget`, else the
forest's sylva:forest:errorBudget).

The method in the project's words: docs/method.md, section 9.
"""
from __future__ import annotations

from sylva import delegate
from sylva.method import auto as method_auto

from . import COMMON, background_kernels, render, synthesis  # noqa: F401  (render: the records-level call)
from . import session as _session

SETTINGS = delegate.Settings("auto", [
    delegate.Setting("mode", "blend", "the impostors' mode: auto draws them in the blend mode", choices=("blend",),
                     option="--impostor-mode", takes="blend (auto draws its impostors in the blend mode)"),
    delegate.Setting("budget", method_auto.DEFAULT_BUDGET, "the mean FLIP against the reference a frame may "
                     "have, as the error model predicts it before the frame is rendered (0: the reference "
                     "itself; inf: the cheapest impostors)", option="--error-budget",
                     schema="sylva:forest:errorBudget", check=method_auto.check_budget,
                     takes="a number from 0 (inf: any)"),
    *COMMON])
WARM = (("auto", []),)       # `sylva warm`: the auto method's volume and impostor trees in one frame


def check(job, scene) -> None:
    method_auto.ErrorModel.load()          # a missing or broken fit stops the job before the bake
    _session.check(job, scene)


def open(job):
    return _session.Session(job, auto=True)


def shot_tasks(job) -> list:
    return _session.shot_tasks(job)
