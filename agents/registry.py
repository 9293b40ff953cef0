"""The one agent registry: name -> :class:`AgentSpec`, and agents of your own as ``package.module:Attribute``.

    make_agent("oracle")                                   # a registered baseline
    make_agent("editwm", checkpoints="checkpoints/default")  # a learned planner (imports torch on this call only)
    make_agent("my_pkg.my_module:MyAgent?speed=20")        # your own Agent subclass or factory, with options
    variant_of("normal_only")                              # 'normal': its agents.editwm.planner variant (None: none)

Every runner that takes ``--agents`` (benchmarks.closed_loop, benchmarks.video, benchmarks.record) resolves its
names here. An agent text is ``NAME[?KEY=VALUE[&KEY=VALUE...]]``:

* ``NAME`` is a registered name (:func:`available_agents`) or ``package.module:Attribute`` (``Attribute`` may be
  dotted), an :class:`agents.Agent` subclass or a factory returning an Agent, importable where the runner (and its
  worker processes: put its folder on ``PYTHONPATH``) runs;
* each ``VALUE`` is read as JSON where it parses (``20``, ``true``, ``"x"``, ``null``) and as a plain string
  otherwise; values cannot hold ``,`` (the separator of ``--agents``) or ``&``.

The options go to the constructor / factory as keyword arguments. Runner-wide options (``--checkpoints``,
``--bf16``) reach only agents whose spec lists them in :attr:`AgentSpec.takes` (the learned planners).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import json
from dataclasses import dataclass, field
from typing import Any, Callable

from agents.base import Agent
from agents.baselines import ConstantVelocityAgent, ExpertAgent, KeepLaneAgent, OracleAgent, RandomAgent

__all__ = ["AgentSpec", "AgentError", "REGISTRY", "register", "agent_spec", "make_agent", "available_agents",
           "variant_of", "variants", "is_learned", "BASELINES", "LEARNED", "LEARNED_OPTIONS"]

LEARNED_OPTIONS = ("checkpoints", "bf16", "threads")
"""The runner-wide options the learned planners take (checkpoint root, bfloat16 world model, torch threads)."""


class AgentError(ValueError):
    """An agent text or spec that cannot make an agent: unknown name, bad options, a module that does not import,
    a missing attribute, or something that is not an :class:`agents.Agent`."""


@dataclass(frozen=True)
class AgentSpec:
    """How to make one agent.

    Attributes:
        name: the name runners show and write in their rows (for your own agents: the whole agent text).
        factory: an Agent subclass or a callable returning an Agent, or ``"package.module:Attribute"`` imported on
            first use (so the registry can list the learned planners without importing torch).
        description: one line for listings.
        variant: the agents.editwm.planner variant ('nofuture', 'normal', 'editwm') of a learned planner, else None.
        learned: a learned planner (needs checkpoints and the cameras).
        privileged: it reads privileged info (a reference such as the expert or the oracle, not a planner).
        takes: the runner-wide options (``LEARNED_OPTIONS``) its factory accepts; a runner passes only these.
        options: keyword arguments always given to the factory (from ``NAME?KEY=VALUE``).
    """

    name: str
    factory: Callable[..., Agent] | str
    description: str = ""
    variant: str | None = None
    learned: bool = False
    privileged: bool = False
    takes: tuple[str, ...] = ()
    options: dict = field(default_factory=dict)

    def select(self, runner_options: dict) -> dict:
        """The part of ``runner_options`` (e.g. {"checkpoints": ..., "bf16": ...}) this agent takes (``takes``) and
        does not fix in its own ``options`` (``editwm?bf16=true`` keeps its bf16 whatever the runner's)."""
        return {k: v for k, v in runner_options.items() if k in self.takes and k not in self.options}


REGISTRY: dict[str, AgentSpec] = {}
"""Registered agents by name, in registration order (baselines first, then the learned planners)."""


def register(spec: AgentSpec) -> AgentSpec:
    """Add ``spec`` under ``spec.name``; AgentError if the name is taken or is not a plain name."""
    if not spec.name or any(c in spec.name for c in ":?&,= "):
        raise AgentError(f"a registered agent name must be non-empty without ':?&,= ' or spaces, got {spec.name!r}")
    if spec.name in REGISTRY:
        raise AgentError(f"agent {spec.name!r} is already registered ({REGISTRY[spec.name].description})")
    REGISTRY[spec.name] = spec
    return spec


for _cls, _text in ((ExpertAgent, "IDM/MOBIL expert plan from the forecast, in trajectory mode (privileged)"),
                    (OracleAgent, "argmax of the candidates' true EPDMS: the pool's ceiling (privileged)"),
                    (ConstantVelocityAgent, "straight ahead at the current speed (trajectory mode)"),
                    (KeepLaneAgent, "the keep-lane, same-speed candidate, always"),
                    (RandomAgent, "a uniformly random candidate (seeded by reset)")):
    register(AgentSpec(_cls.name, _cls, _text, privileged=_cls.privileged))
for _name, _variant, _cls, _text in (
        ("nofuture", "nofuture", "NoFutureAgent", "learned scorer on the current scene only (stage 3)"),
        ("normal_only", "normal", "NormalOnlyAgent", "learned scorer on the Normal world model's futures (stage 4)"),
        ("editwm", "editwm", "EditWMAgent", "learned scorer on EditWM's corrected futures (stage 4)")):
    register(AgentSpec(_name, f"agents.editwm.agent:{_cls}", _text, variant=_variant, learned=True,
                       takes=LEARNED_OPTIONS))
del _cls, _text, _name, _variant

BASELINES = tuple(n for n, s in REGISTRY.items() if not s.learned)
"""Names of the built-in baselines (they take no runner options)."""
LEARNED = tuple(n for n, s in REGISTRY.items() if s.learned)
"""Names of the built-in learned planners: nofuture, normal_only, editwm."""


def available_agents() -> list[str]:
    """Every registered name: the baselines, then the learned planners."""
    return list(REGISTRY)


def _parse_options(text: str, query: str) -> dict:
    options = {}
    for part in query.split("&"):
        key, eq, value = part.partition("=")
        if not eq or not key.isidentifier():
            raise AgentError(f"agent {text!r}: options must be KEY=VALUE pairs joined by '&' (KEY a Python "
                             f"identifier), e.g. 'my_pkg.mod:MyAgent?speed=20&lane=1'; got {part!r}")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return options


def agent_spec(text: str | AgentSpec) -> AgentSpec:
    """The spec of an agent text ``NAME[?KEY=VALUE&...]`` (see the module docstring); imports nothing.

    Raises AgentError for an unknown name (listing the registered ones) or malformed options."""
    if isinstance(text, AgentSpec):
        return text
    if not isinstance(text, str) or not text.strip():
        raise AgentError(f"an agent must be a registered name or 'package.module:Attribute', got {text!r}")
    text = text.strip()
    base, _, query = text.partition("?")
    options = _parse_options(text, query) if query else {}
    if base in REGISTRY:
        spec = REGISTRY[base]
        return dataclasses.replace(spec, name=text, options={**spec.options, **options}) if query else spec
    module, colon, attr = base.partition(":")
    if colon and module and attr:
        return AgentSpec(text, base, f"{base} (your own agent)", options=options)
    raise AgentError(f"unknown agent {base!r}; available: {', '.join(REGISTRY)}; or your own agent as "
                     "'package.module:Attribute' (an agents.Agent subclass or a factory returning one)")


def _load(spec: AgentSpec) -> Callable[..., Agent]:
    """The factory of ``spec``, imported where it is a 'module:attribute' text."""
    if not isinstance(spec.factory, str):
        factory = spec.factory
    else:
        module_name, _, path = spec.factory.partition(":")
        try:
            obj = importlib.import_module(module_name)
        except ImportError as e:
            raise AgentError(f"agent {spec.name!r}: cannot import module {module_name!r} ({type(e).__name__}: {e}); "
                             "is its folder on sys.path / PYTHONPATH (for worker processes too)?") from e
        for part in path.split("."):
            if not hasattr(obj, part):
                public = [n for n in dir(obj) if not n.startswith("_")]
                raise AgentError(f"agent {spec.name!r}: module {module_name!r} has no attribute {path!r} (public "
                                 f"names: {', '.join(public[:20])}{', ...' if len(public) > 20 else ''})")
            obj = getattr(obj, part)
        factory = obj
    if inspect.isclass(factory) and not issubclass(factory, Agent):
        raise AgentError(f"agent {spec.name!r}: {factory.__module__}.{factory.__qualname__} is not an agents.Agent "
                         "subclass (subclass agents.Agent and implement act(obs, info))")
    if not callable(factory):
        raise AgentError(f"agent {spec.name!r}: {spec.factory!r} is a {type(factory).__name__}, not an agents.Agent "
                         "subclass or a factory returning one")
    return factory


def make_agent(name_or_spec: str | AgentSpec, **options: Any) -> Agent:
    """A new agent from a registered name, an agent text (``NAME?KEY=VALUE``, ``package.module:Attribute``) or a
    spec; ``options`` go to its constructor / factory after the spec's own options (and win over them).

    Raises AgentError (unknown name, import failure, missing attribute, options the factory does not take, a
    result that is not an Agent); a learned planner's FileNotFoundError / ValueError on missing or mismatched
    checkpoints pass through."""
    spec = agent_spec(name_or_spec)
    factory = _load(spec)
    kwargs = {**spec.options, **options}
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin or C callable: let the call itself check
        signature = None
    if signature is not None:
        try:
            signature.bind(**kwargs)
        except TypeError as e:
            params = [p for p in signature.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
            raise AgentError(f"agent {spec.name!r} cannot be made with options {kwargs} ({e}); it takes: "
                             f"{', '.join(p.name for p in params) or 'no options'}") from None
    agent = factory(**kwargs)
    if not isinstance(agent, Agent):
        raise AgentError(f"agent {spec.name!r}: {spec.factory!r} returned a {type(agent).__name__}, not an "
                         "agents.Agent (subclass agents.Agent and implement act(obs, info))")
    return agent


def variant_of(name: str) -> str | None:
    """The planner variant of agent ``name`` ('nofuture', 'normal', 'editwm'), None for agents without one."""
    return agent_spec(name).variant


def variants() -> dict[str, str]:
    """Agent name -> planner variant of every registered learned planner (agents.editwm.planner.VARIANTS)."""
    return {name: spec.variant for name, spec in REGISTRY.items() if spec.variant is not None}


def is_learned(name: str) -> bool:
    """True for a learned planner (needs checkpoints and the cameras); False for any other or an unknown text."""
    try:
        return agent_spec(name).learned
    except AgentError:
        return False
