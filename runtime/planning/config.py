"""Planner settings (TOML table ``[planner]``), validated on construction."""
from __future__ import annotations

from dataclasses import dataclass

from ..config import positive


@dataclass(frozen=True)
class PlannerConfig:
    """A* on the map stage's inflated grid.

    A step into a cell costs its length (1 or sqrt 2 cells) times the cell's multiplier:
    ``1 + cost_weight * cost / 252`` on the inflation ramp (so 1 in open space), ``1 + unknown_cost`` for an
    unknown cell when ``unknown_traversable`` is on; lethal cells (and unknown ones when it is off) are walls.
    Every multiplier is >= 1, so the octile heuristic stays admissible.
    """
    unknown_traversable: bool = False   # plan through unknown cells (the map stage's lethal mask still wins)
    cost_weight: float = 3.0            # extra cost of a cell at the top of the inflation ramp, per free cell
    unknown_cost: float = 1.0           # extra cost of an unknown cell, per free cell (only if traversable)
    max_expansions: int = 2_000_000     # search bound; beyond it the query fails with PlannerTimedOut
    deadline_check_every: int = 16_384  # expansions between calls of the caller's ``expired()``
    heuristic_weight: float = 1.0       # > 1 is weighted A*: fewer expansions, paths up to that factor longer
    prune: bool = True                  # line-of-sight shortcutting of the cell path
    prune_keep_cost: int = 150          # ... never skipping a cell whose cost byte is this or more (< ~0.34 m from
                                        # a wall: a door narrower than ~0.68 m); 256 = off. 126 (~0.37 m) also
                                        # caught 0.72 m doors but left staircases round corridor corners
    door_keep_cost: int = 60            # ... nor one of this cost or more (< ~0.365 m from a wall's face) with lethal cells
                                        # on opposite sides of it (a door under ~0.73 m, lead_in.door_cells);
                                        # such cells are tight: lead-ins and entries; 256 = off
    start_escape_radius_m: float = 0.0  # a start inside lethal cells may step to the nearest free cell this close
    lead_in_m: float = 0.5              # the path meets a tight opening's axis this far before it and leaves it as
                                        # far beyond (lead_in.py); 0 = off
    turn_leads: bool = True             # where the robot can turn nowhere on a door's axis (a corner door), the lead-in
                                        # is a turn point beside the axis merging onto it (lead_in.py); false: the
                                        # longest straight run
    heading_lead_m: float = 1.5         # where the robot cannot turn (start cost > 0) and the path leaves > 45 deg off
                                        # its heading, the path first runs straight ahead or back, up to this far,
                                        # to a cell where it can (heading_start.py); 0 = off
    centre_runs: bool = False           # a straight tight run is moved onto its opening's centre line (lead_in.py;
                                        # experimental, off: see there for what it did)

    def __post_init__(self) -> None:
        if self.cost_weight < 0:
            raise ValueError(f"cost_weight must be >= 0 (got {self.cost_weight})")
        if self.unknown_cost < 0:
            raise ValueError(f"unknown_cost must be >= 0 (got {self.unknown_cost})")
        for name in ("prune_keep_cost", "door_keep_cost"):
            if not 0 <= getattr(self, name) <= 256:
                raise ValueError(f"{name} must be in [0, 256] (got {getattr(self, name)})")
        positive("max_expansions", self.max_expansions)
        positive("deadline_check_every", self.deadline_check_every)
        if not self.heuristic_weight >= 1.0:
            raise ValueError(f"heuristic_weight must be >= 1 (got {self.heuristic_weight})")
        if self.heading_lead_m < 0:
            raise ValueError(f"heading_lead_m must be >= 0 (got {self.heading_lead_m})")
        if self.lead_in_m < 0:
            raise ValueError(f"lead_in_m must be >= 0 (got {self.lead_in_m})")
        if self.start_escape_radius_m < 0:
            raise ValueError(f"start_escape_radius_m must be >= 0 (got {self.start_escape_radius_m})")
