"""When a training run stops: evaluations on fixed starts between updates decide
(:class:`BudgetConfig`, kept by :class:`Schedule`; :func:`dexman.rl.runs.train` runs them)."""

from __future__ import annotations

from dataclasses import dataclass

from dexman.errors import InvalidInputError

__all__ = ["BudgetConfig", "Schedule"]


@dataclass(frozen=True)
class BudgetConfig:
    """When training stops, decided between updates from evaluations on fixed starts.

    Every ``eval_every`` updates (and before the first) the policy acts with its mean action
    from frame 0 in ``eval_rollouts`` worlds whose object starts are drawn once (perturbed as
    in training, a seed of their own: held out from training's and the final evaluation's).
    An evaluation scores its success rate and its tracked share (the mean share of the
    reference's frames before an episode ended; 1 when all succeed); one is *better* than
    the best so far when its success rate is higher, or equal with a tracked share higher by
    ``min_delta``. A run *progresses* at an evaluation whose success rate is above, or whose
    tracked share is ``min_delta`` above, those of the evaluation where it last progressed
    (the first evaluation's to begin with): a long demo is often tracked further and further,
    a little at a time, for many updates before its first success. Training stops

    * ``"learnt"``: ``learnt_evaluations`` evaluations in a row reach ``learnt`` success (by
      default every start: 15 of 16 twice stopped the bundled two-hand lift at a policy that
      succeeds 8 times in 10);
    * ``"not progressing"``: ``patience`` updates without progress while no evaluation has
      succeeded more often than ``give_up_success``: a demo that yields nothing (out of reach,
      badly perceived). One that succeeds at times trains its budget: its success swings
      between evaluations, so a quiet stretch says little about what comes after;
    * ``"budget"``: at :attr:`TrainConfig.updates`, unless it progressed within the last
      ``extend_window`` updates (after the start): then it goes on while that holds, up to
      ``extend`` times ``updates`` more.

    With ``keep = "best"`` the policy that is evaluated afterwards (and curated) is the one of
    the best evaluation, so a run never ends below the policy it started from (the retargeted
    replay, as the residuals start near zero); ``"last"``: the last update's. Evaluations
    never change what an update does: a run stopped at update ``k`` has the same first ``k``
    updates as one without them. ``eval_every = 0``: no evaluations, exactly ``updates``."""

    eval_every: int = 10
    eval_rollouts: int = 16
    learnt: float = 1.0
    learnt_evaluations: int = 2
    patience: int = 100
    give_up_success: float = 0.0
    min_delta: float = 0.02
    extend: float = 0.5
    extend_window: int = 50
    keep: str = "best"

    def __post_init__(self) -> None:
        for key in ("eval_every", "patience", "extend_window"):
            v = getattr(self, key)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise InvalidInputError(f"budget.{key}: an integer >= 0, got {v!r}")
        for key in ("eval_rollouts", "learnt_evaluations"):
            v = getattr(self, key)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidInputError(f"budget.{key}: a positive integer, got {v!r}")
        for key in ("learnt", "give_up_success", "min_delta", "extend"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 1):
                raise InvalidInputError(f"budget.{key}: a share in [0, 1], got {v!r}")
        if self.keep not in ("best", "last"):
            raise InvalidInputError(f"budget.keep: 'best' or 'last', got {self.keep!r}")


class Schedule:
    """The state of a run's :class:`BudgetConfig` over a default budget of ``updates``: its
    evaluations, the best one and its policy, and the reason it stopped; kept in the
    checkpoint (:meth:`state`)."""

    def __init__(self, budget: BudgetConfig, updates: int, state: dict | None = None) -> None:
        self.budget, self.updates = budget, updates
        state = state or {}
        self.evaluations: list[dict] = list(state.get("evaluations", []))
        self.best: dict | None = state.get("best")
        self.best_model: dict | None = state.get("best_model")
        self.stop: str | None = state.get("stop")

    def state(self) -> dict:
        keys = ("evaluations", "best", "best_model", "stop")
        return {k: getattr(self, k) for k in keys}

    def summary(self) -> dict:
        """What ``budget.json`` and the evaluation report: the stop, the best evaluation, all
        of them (no policy)."""
        return {"stop": self.stop, "best": self.best, "evaluations": self.evaluations}

    @property
    def cap(self) -> int:
        """The most updates the run may reach."""
        b = self.budget
        return self.updates + (round(b.extend * self.updates) if b.eval_every else 0)

    def due(self, updates: int) -> bool:
        every = self.budget.eval_every
        return every > 0 and (updates % every == 0 or updates in (self.updates, self.cap))

    def record(self, row: dict, model=None) -> bool:
        """Adds an evaluation (``update``, ``success_rate``, ``tracked``) of ``model`` (a
        ``torch.nn.Module``, whose weights are kept when it is the best); True when it is the
        new best."""
        b, best = self.budget, self.best
        self.evaluations.append(row)
        if (best is None or row["success_rate"] > best["success_rate"]
                or (row["success_rate"] == best["success_rate"]
                    and row["tracked"] >= best["tracked"] + b.min_delta)):  # fmt: skip
            self.best = row
            if model is not None:
                self.best_model = {k: v.clone() for k, v in model.state_dict().items()}
            return True
        return False

    def streak(self) -> int:
        """How many of the last evaluations in a row reached the ``learnt`` success."""
        n = 0
        for e in reversed(self.evaluations):
            if e["success_rate"] < self.budget.learnt:
                break
            n += 1
        return n

    def decide(self, updates: int, evaluated: bool) -> str | None:
        """The reason to stop after ``updates`` updates, or None to go on."""
        b = self.budget
        if not b.eval_every:
            return "budget" if updates >= self.updates else None
        if not evaluated:
            return None
        if self.streak() >= b.learnt_evaluations:
            return "learnt"
        first, last = self.evaluations[0]["update"], self.progressed()
        if updates - last >= b.patience and self.best["success_rate"] <= b.give_up_success:
            return "not progressing"
        improving = updates - last <= b.extend_window and last > first
        if updates >= self.updates and (updates >= self.cap or not improving):
            return "budget"
        return None

    def progressed(self) -> int:
        """The update of the last evaluation at which the run progressed (see
        :class:`BudgetConfig`)."""
        d = self.budget.min_delta
        at, success, tracked = 0, -1.0, -1.0
        for e in self.evaluations:
            if e["success_rate"] > success or e["tracked"] >= tracked + d:
                at = e["update"]
                success = max(success, e["success_rate"])
                tracked = max(tracked, e["tracked"])
        return at
