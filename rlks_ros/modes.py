"""The tuning modes: one registry of how each method uses the source knowledge.

A mode is a name resolved once to a frozen `ModeSpec` (as Stable-Baselines3 resolves a policy's
name): what it takes from the source task, what it asks the knowledge per update, whether the
negative-transfer guard can watch it, and which experiments (and the tuner node) run it. Every list
of modes (CLI choices, the node's parameter constraint, the experiments' method lists) and every
"does this mode use knowledge" question is answered here. A mode with the guard on is written with
the suffix ``+guard`` (``ks-init+guard``), one whose knowledge is checked by a greedy rollout before it
is used with ``+check`` (the gridworld's tables).

This module imports nothing of the project; the learners read the spec (`use`) to configure
themselves (`rlks_ros.tuning.learner.mode_config`, the experiments' agents).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["Use", "ModeSpec", "Resolved", "MODES", "GUARD_SUFFIX", "CHECK_SUFFIX", "DOMAINS",
           "PRODUCT_MODE", "resolve", "names", "spec"]


class Use(Enum):
    """How a mode's learner gets the source knowledge."""

    NONE = "none"
    """No source task at all (naive)."""
    PRETRAIN = "pretrain"
    """The learner first learns on the source task itself (pretrained)."""
    SHAPING = "shaping"
    """The paper's shaped cost R' of eqs. 9-10, with Q' (rlks)."""
    POTENTIAL = "potential"
    """Potential-based shaping with V' = min_u Q' (Ng et al. 1999; pbrs)."""
    VALUE_INIT = "value_init"
    """The critic (or Q-table) starts from Q' (qinit)."""
    POLICY_INIT = "init"
    """The actor starts from the knowledge's own policy, the critic from alpha_0 Q' (ks-init)."""
    GUIDED = "guided"
    """The actor's objective is guided through the knowledge: Q_hat + alpha_i Q' (ks-guided)."""
    INIT_GUIDED = "init+guided"
    """Both (ks-init+guided)."""
    CONTROL = "model"
    """No learner: the knowledge's model or table acts (model)."""
    COST_SCALE = "cost_scale"
    """A control without knowledge: R' = (1 + alpha_i) R (cost-scaled)."""


DOMAINS = ("gridworld", "cartpole", "prosthesis", "node")
"""Where a mode runs: the three experiments, and the tuner node (session, launch)."""


@dataclass(frozen=True)
class ModeSpec:
    """One tuning mode."""

    name: str
    use: Use
    summary: str
    domains: frozenset[str]
    """Where it runs (`DOMAINS`)."""
    query: str | None = None
    """What an update asks the knowledge: 'value' (Q'(x, u)), 'state_value' (V'(x)), or None."""
    alpha_sweep: bool = False
    """Run once per alpha_0 of an experiment's ``--alphas`` (else one fixed weight or none)."""
    guard: frozenset[str] = frozenset()
    """Where the negative-transfer guard can watch it (``+guard``): the tables of the gridworld,
    the coupled F_s of the cart-pole and the prosthesis."""
    check: frozenset[str] = frozenset()
    """Where its knowledge can be checked before it is used (``+check``: one greedy rollout of Q' on
    the target decides whether the learner starts from it)."""
    coupled: bool = False
    """Prosthesis and cart-pole: its knowledge is the coupled source model F_s (else per-phase Q')."""
    shuffled: bool = False
    """A control: Q' with its states shuffled (the knowledge's structure destroyed)."""
    paper: bool = False
    """The paper's method or one of its baselines (every experiment runs these by default)."""
    adapts: bool = False
    """Mode model-adapt: the model-based tuner also learns the subject's J from its own steps."""
    all_errors: bool = False
    """Prosthesis: every phase's learner sees all eight errors, as the ks-* modes' learners do (a
    control without knowledge for their wider input)."""

    @property
    def uses_knowledge(self) -> bool:
        """It takes Q' (or the model behind it) from the source task."""
        return self.use not in (Use.NONE, Use.PRETRAIN, Use.COST_SCALE)

    @property
    def has_learner(self) -> bool:
        return self.use is not Use.CONTROL


def _m(name: str, use: Use, summary: str, domains: str, guard: str = "", **kw: object) -> ModeSpec:
    """A spec; a mode the guard watches in the gridworld can also be checked there (``+check``)."""
    g = frozenset(guard.split())
    check = frozenset({"gridworld"}) & g
    return ModeSpec(name, use, summary, frozenset(domains.split()), guard=g, check=check,
                    **kw)  # type: ignore[arg-type]


_ALL = "gridworld cartpole prosthesis node"
_EXPERIMENTS = "gridworld cartpole prosthesis"
MODES: dict[str, ModeSpec] = {m.name: m for m in (
    _m("naive", Use.NONE, "the learner alone, from scratch", _ALL, paper=True),
    _m("naive8", Use.NONE, "control: the learner alone, seeing all eight errors as the ks-* modes do",
       "prosthesis", all_errors=True),
    _m("pretrained", Use.PRETRAIN, "the learner first trained on the source task", "cartpole prosthesis",
       paper=True),
    _m("rlks", Use.SHAPING, "the paper's RL-KS: R' = R + alpha_i [Q'(x, u) - gamma Q'(x', u')]", _ALL,
       "gridworld", query="value", alpha_sweep=True, paper=True),
    _m("rlks-shuffled", Use.SHAPING, "control: RL-KS with Q' shuffled over the states", "gridworld",
       "gridworld", query="value", alpha_sweep=True, shuffled=True),
    _m("cost-scaled", Use.COST_SCALE, "control: R' = (1 + alpha_i) R, no knowledge", "gridworld",
       alpha_sweep=True),
    _m("pbrs", Use.POTENTIAL, "potential-based shaping with V' = min_u Q'", _EXPERIMENTS, "gridworld",
       query="state_value", paper=True),
    _m("qinit", Use.VALUE_INIT, "the critic (Q-table) initialised to Q'", _EXPERIMENTS, "gridworld",
       paper=True),
    _m("ks-init", Use.POLICY_INIT, "actor from the knowledge's policy, critic from alpha_0 Q'", _ALL,
       _EXPERIMENTS, coupled=True),
    _m("ks-guided", Use.GUIDED, "the actor's objective guided through the knowledge", _ALL, _EXPERIMENTS,
       coupled=True),
    _m("ks-init+guided", Use.INIT_GUIDED, "ks-init and ks-guided together", _ALL, _EXPERIMENTS,
       coupled=True),
    _m("model", Use.CONTROL, "no learning: the knowledge acts (Gauss-Newton, LQR, greedy in Q')", _ALL,
       "cartpole prosthesis", coupled=True),
    _m("model-adapt", Use.CONTROL, "no learner: Gauss-Newton on F_s, its J learnt from the subject's steps",
       "prosthesis node", "prosthesis", coupled=True, adapts=True),
)}
"""Every mode, in table order."""

GUARD_SUFFIX = "+guard"
CHECK_SUFFIX = "+check"
PRODUCT_MODE = "model"
"""The default of `rlks session` (`make run`): the mode that did best on the validation subjects
(0.10 and 0.105, their own seeds) at a typical stride variability with the loop for a person, never
chosen on reported targets. The rule: the most runs whose final impedance puts the person's long-run
mean gait inside tolerance, among the modes with at least 95 % of their declared successes true;
then the lowest median cycles to declared success (docs/prosthesis.md). There the model-based tuner
on the source's F_s (20 of 20, median 38) beat every learner (the best, ks-init+guided: 18 of 20,
median 42). The same tuner learning the subject's J from its steps (model-adapt) was truly in
tolerance in fewer of the 100 validation runs (77 against 84), so it is not the default. On the
deterministic plant with the paper's loop the same rule picked ks-init (docs/knowledge_modes.md)."""


@dataclass(frozen=True)
class Resolved:
    """A mode name resolved: its spec and whether the guard is on."""

    spec: ModeSpec
    guard: bool = False
    check: bool = False

    @property
    def name(self) -> str:
        return self.spec.name + (GUARD_SUFFIX if self.guard else "") + (CHECK_SUFFIX if self.check else "")


def resolve(name: str, domain: str | None = None) -> Resolved:
    """``'ks-init+guard'`` -> (the ks-init spec, guard on); ValueError naming what is allowed."""
    base, guard, check = name, False, False
    if base.endswith(CHECK_SUFFIX):
        base, check = base[: -len(CHECK_SUFFIX)], True
    elif base.endswith(GUARD_SUFFIX):
        base, guard = base[: -len(GUARD_SUFFIX)], True
    where = f" in {domain}" if domain else ""
    if base not in MODES or (domain is not None and domain not in MODES[base].domains):
        allowed = names(domain, guarded=True, checked=True) if domain is not None else list(MODES)
        raise ValueError(f"mode = {name!r} is not allowed{where}: one of {allowed}")
    domains = {domain} if domain is not None else set(DOMAINS)
    m = MODES[base]
    for on, suffix, ok in ((guard, GUARD_SUFFIX, m.guard), (check, CHECK_SUFFIX, m.check)):
        if on and not ok & domains:
            raise ValueError(f"mode = {name!r} is not allowed{where}: {suffix} goes with {base!r} "
                             + (f"only in {sorted(ok)}" if ok else "nowhere (it uses no knowledge to watch)"))
    return Resolved(m, guard, check)


def names(domain: str, guarded: bool = False, paper: bool = False, checked: bool = False) -> list[str]:
    """The modes of ``domain`` in table order; with ``guarded`` (``checked``) also every ``+guard``
    (``+check``) variant, after its mode; with ``paper`` only the paper's method and its baselines."""
    if domain not in DOMAINS:
        raise ValueError(f"domain = {domain!r} is not allowed: one of {DOMAINS}")
    out = []
    for m in MODES.values():
        if domain in m.domains and (m.paper or not paper):
            out.append(m.name)
            if guarded and domain in m.guard:
                out.append(m.name + GUARD_SUFFIX)
            if checked and domain in m.check:
                out.append(m.name + CHECK_SUFFIX)
    return out


def spec(name: str) -> ModeSpec:
    """The spec of a mode name (the ``+guard`` suffix ignored)."""
    return resolve(name).spec
