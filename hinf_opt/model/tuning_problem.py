"""`TuningProblem`: the single-model shorthand of a `Problem` (one plant, channels on one grid, a
damping floor), the thesis' form."""

from __future__ import annotations

from typing import Sequence

from ..errors import ModelError
from .closed_loop import Loop
from .problem import Problem
from .systems import GeneralizedPlant
from .terms import ControllerStable, Damping, Hinf, NormBound, Stable

__all__ = ["TuningProblem"]


class TuningProblem(Problem):
    """The single-model shorthand: ``TuningProblem(plant, loops, channels, grid,
    min_damping=..., controller_pole_margin=..., objective_lower_bound=...)`` is

        Problem(plant, loops, objective=[Hinf(ch.inputs, ch.outputs, grid=grid) for ch in channels],
                constraints=[Damping(min_damping), Stable(),
                             ControllerStable(controller_pole_margin),
                             NormBound(objective terms, lower=objective_lower_bound)])
    """

    def __init__(self, plant: GeneralizedPlant, loops: Sequence[Loop], channels, grid, *,
                 min_damping: float | None = None, controller_pole_margin: float | None = 1e-6,
                 objective_lower_bound: float | None = None, name: str = "",
                 variant: str | None = None, x0=None, notes: Sequence[str] = (),
                 stability_margin: float = 1e-6, refine: int | bool = 0):
        from .channels import Channel, validate_grid

        self.__dict__["_declared"] = dict(
            plant=plant, loops=loops, channels=channels, grid=grid, min_damping=min_damping,
            controller_pole_margin=controller_pole_margin,
            objective_lower_bound=objective_lower_bound, name=name, variant=variant, x0=x0,
            notes=notes, stability_margin=stability_margin, refine=refine)

        if isinstance(channels, (Channel, dict)) or (
                isinstance(channels, tuple) and len(channels) == 2 and
                isinstance(channels[0], (str, list, tuple)) and
                not isinstance(channels[0], (Channel, dict))):
            channels = [channels]
        self.channels = [Channel.coerce(c) for c in channels]
        if not self.channels:
            raise ModelError("at least one objective channel is needed")
        self.grid = validate_grid(grid)
        if min_damping is not None:
            min_damping = float(min_damping)
            if not (0.0 <= min_damping < 1.0):
                raise ModelError(f"min_damping must lie in [0, 1) (a floor on the damping "
                                 f"ratio; stability is always required), got {min_damping}")
        if controller_pole_margin is not None and not controller_pole_margin >= 0:
            raise ModelError(f"controller_pole_margin must be >= 0, got "
                             f"{controller_pole_margin}")
        self.plant = plant
        self.min_damping = min_damping
        self.controller_pole_margin = controller_pole_margin
        self.objective_lower_bound = objective_lower_bound
        self.stability_margin = stability_margin
        terms = [Hinf(c.inputs, c.outputs, grid=self.grid, name=c.name) for c in self.channels]
        cons: list = [Stable(stability_margin), ControllerStable(controller_pole_margin)]
        if min_damping is not None:
            cons.insert(0, Damping(min_damping))
        if objective_lower_bound is not None:
            cons.append(NormBound(tuple(terms), lower=float(objective_lower_bound)))
        super().__init__(plant, loops, terms, cons, name=name, variant=variant, x0=x0,
                         notes=notes, refine=refine)

    def with_structures(self, structures, *, x0=None):
        unknown = [k for k in structures if k not in [lp.name for lp in self.loops]]
        if unknown:
            raise ModelError(f"with_structures: unknown loop(s) {unknown}")
        loops = [lp.with_structure(structures[lp.name]) if lp.name in structures else lp
                 for lp in self.loops]
        return TuningProblem(self.plant, loops, self.channels, self.grid,
                             min_damping=self.min_damping,
                             controller_pole_margin=self.controller_pole_margin,
                             objective_lower_bound=self.objective_lower_bound, name=self.name,
                             variant=self.variant, x0=x0, notes=self.notes,
                             stability_margin=self.stability_margin, refine=self.refine)
