"""`params.yaml:train` — networks, Levenberg–Marquardt, Adam comparison, split."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from pipeline.core.params import Section


class SplitParams(Section):
    """Grouped split by (task, position_index): every repetition of a position in one part."""

    train: float = Field(default=0.70, gt=0, lt=1)
    val: float = Field(default=0.15, gt=0, lt=1)
    test: float = Field(default=0.15, gt=0, lt=1)
    # Positions at the min/max of a context coordinate always train, plus this many leading
    # positions of the farthest-point order: held-out positions are interpolations.
    train_extremes: bool = True
    anchors: int = Field(default=0, ge=0, le=20)

    @model_validator(mode="after")
    def _sums_to_one(self) -> SplitParams:
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"train + val + test must be 1, got {total}")
        return self


class LMParams(Section):
    """Levenberg–Marquardt (paper eqs 13–18; Lourakis 2005 / Nielsen damping update)."""

    max_iter: int = Field(default=300, ge=1, le=100_000)  # N_MAX
    eps_grad: float = Field(default=1e-9, gt=0)  # eps1 on max |J^T eps|
    eps_step: float = Field(default=1e-10, gt=0)  # eps2 on |delta| relative to |p|
    mu_init: float = Field(default=1e-3, gt=0)  # tau: mu0 = tau * max diag(J^T J)
    patience: int = Field(default=25, ge=1)  # accepted steps without a better validation loss
    restarts: int = Field(default=8, ge=1, le=50)
    # best: the restart best on validation; average: the mean of all restarts, one network of
    # restarts x hidden units (`pipeline.train.networks.average_restarts`)
    combine: Literal["best", "average"] = "average"
    weight_decay: float = Field(default=0.0, ge=0.0, le=10.0)  # ridge on every parameter
    # samples per block of the normal-equation sums: bounds memory, not the results
    sample_block: int = Field(default=64, ge=16, le=1_000_000)
    # early_stopping: stop each restart on validation (patience); bayesian: MacKay/Foresee-Hagan
    # evidence, one alpha per group (hidden, goal row, DMP rows) and beta re-estimated every
    # accepted step, no early stopping (`pipeline.train.networks.train_lm`)
    regularisation: Literal["early_stopping", "bayesian"] = "early_stopping"
    # bayesian: stop when gamma, E_D and E_W change by less than this (relative) for 5 steps
    bayes_tolerance: float = Field(default=1e-4, gt=0, lt=1)

    @model_validator(mode="after")
    def _one_regulariser(self) -> LMParams:
        if self.regularisation == "bayesian" and self.weight_decay != 0.0:
            raise ValueError("weight_decay must be 0 with regularisation: bayesian (the "
                             "evidence sets the ridge per parameter group)")
        return self


class AdamParams(Section):
    lr: float = Field(default=0.01, gt=0, lt=1)
    max_epochs: int = Field(default=3000, ge=1, le=1_000_000)
    patience: int = Field(default=300, ge=1)


class ReferenceGPParams(Section):
    """The Gaussian-process reference learner of the goal (`pipeline.train.reference`)."""

    enabled: bool = True
    optimizer_restarts: int = Field(default=2, ge=0, le=20)


class TrainParams(Section):
    hidden: int = Field(default=10, ge=1, le=200)  # M, sigmoid hidden neurons
    init_scale: float = Field(default=0.5, gt=0, le=10)  # std of the initial weights
    goal_weight: float = Field(default=100.0, gt=0, le=1000)  # loss weight of Q vs DMP weights
    torch_threads: int = Field(default=1, ge=1, le=64)
    split: SplitParams = SplitParams()
    lm: LMParams = LMParams()
    adam: AdamParams = AdamParams()
    reference_gp: ReferenceGPParams = ReferenceGPParams()
    rerun_test_trials: int = Field(default=3, ge=0, le=50)  # per task


SECTIONS = {"train": TrainParams}
