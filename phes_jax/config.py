"""Run configuration: one frozen tree whose static and traced parts are kept apart.

A config is written (in presets, in ``--set`` keys, in a run's ``config.json``)
as one nested dict, addressed by dotted keys:

====================  =================================================  =======
key                   meaning                                            kind
====================  =================================================  =======
``env``               registered task name                               static
``env.<KEY>``         an override of the task's ``default_config()``     static
``num_envs`` ...      sizes and schedule of the run (see ``Config``)     static
``replay.<FIELD>``    ``replay.ReplayConfig`` fields                     static
``replay.<FIELD>``    ``replay.ReplayHParams`` fields                    traced
``network.<FIELD>``   ``networks.NetworkConfig`` fields                  static
``ddpg.<FIELD>``      ``ddpg.DDPGConfig`` fields                         static
``ddpg.<FIELD>``      ``ddpg.DDPGHParams`` fields                        traced
``sweep``             ``{traced key: [values, ...]}``, a vmapped grid    static
====================  =================================================  =======

In Python the static fields live in frozen dataclasses (``Config`` and its
``replay`` / ``network`` / ``ddpg`` sections): they fix shapes and code paths
and are baked into the compiled program. The traced fields live in
``HParams``, a pytree of float32 scalars that the trainer passes to ``init``
and keeps inside the train state, so that a grid of them runs under
``jax.vmap`` in one program. Only traced keys may be swept.

Everything is checked eagerly, before anything is compiled, with
``ConfigError`` messages that name the key and say how to fix it.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from phes_jax import ddpg, networks, replay

PRESET_DIR = Path(__file__).resolve().parents[1] / "experiments" / "presets"
EXPERIMENTS = ("E0", "E1", "E2", "E3", "baselines")
CPU_PRESET = "cpu"


class ConfigError(ValueError):
    """A configuration is invalid; the message names the key and the fix."""


@struct.dataclass
class HParams:
    """Traced hyperparameters: float32 scalars, sweepable under ``jax.vmap``.

    Attributes:
      replay: the replay's traced scalars (``alpha``, ``beta0``, ``eps``).
      ddpg: the agent's traced scalars (``gamma``, ``polyak``, learning rates, noise, ...).
    """

    replay: replay.ReplayHParams
    ddpg: ddpg.DDPGHParams


# section name -> (static dataclass, traced dataclass or None)
SECTIONS: dict[str, tuple[type, type | None]] = {
    "replay": (replay.ReplayConfig, replay.ReplayHParams),
    "network": (networks.NetworkConfig, None),
    "ddpg": (ddpg.DDPGConfig, ddpg.DDPGHParams),
}


@dataclasses.dataclass(frozen=True)
class Config:
    """The static part of a run, with its traced defaults and sweep grid.

    Attributes:
      env: registered task name, as ``envs.make`` knows it (``FetchPush``, ``PointReach``, ...).
      env_overrides: ``(key, value)`` pairs applied to the task's ``default_config()``
        (``--set env.KEY=VALUE``).
      num_envs: parallel training envs; each plays one episode per cycle.
      seeds: independent runs (own keys, buffer, networks) vmapped in one process.
      seed: base seed; seed index i uses ``fold_in(PRNGKey(seed), i)`` (the same for
        every sweep point, so points are compared on common random numbers).
      epochs: training epochs.
      cycles_per_epoch: cycles (rollout + store + updates + target update) per epoch.
      updates_per_cycle: gradient steps per cycle.
      batch_size: transitions per gradient step.
      eval_episodes: deterministic test episodes per epoch, run as one batch.
      checkpoint_every: epochs between checkpoints (the last epoch is always saved).
      target_every: gradient steps between polyak target updates, counted over the whole
        run (baselines HER: one per 40 updates, i.e. per cycle of its 40); 0 updates the
        targets once per cycle, after its updates.
      replay: static replay options (``replay.ReplayConfig``).
      network: static network options (``networks.NetworkConfig``).
      ddpg: static agent options (``ddpg.DDPGConfig``).
      hparams: traced hyperparameter values (Python floats here).
      sweep: ``(key, values)`` pairs over traced keys; the run covers their grid.
      description: free text saved with the run; nothing trains by it, and a resume does not compare it.
    """

    env: str
    num_envs: int
    seeds: int
    epochs: int
    cycles_per_epoch: int
    updates_per_cycle: int
    batch_size: int
    eval_episodes: int
    replay: Any
    network: Any
    ddpg: Any
    hparams: HParams
    env_overrides: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    checkpoint_every: int = 5
    target_every: int = 0
    sweep: tuple[tuple[str, tuple[float, ...]], ...] = ()
    description: str = ""

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """``env_overrides`` as keyword arguments for ``envs.make``."""
        return dict(self.env_overrides)

    @property
    def num_points(self) -> int:
        """Number of sweep grid points (1 without a sweep)."""
        n = 1
        for _, values in self.sweep:
            n *= len(values)
        return n

    @property
    def num_runs(self) -> int:
        """Independent runs vmapped together: grid points times seeds."""
        return self.num_points * self.seeds

    def validate(self) -> None:
        """Checks every field, the sections and the sweep.

        Raises:
          ConfigError: naming the first invalid key and how to fix it.
        """
        for name in _POSITIVE_INTS:
            _require_int(getattr(self, name), name, minimum=1)
        _require_int(self.seed, "seed", minimum=0)
        _require_int(self.target_every, "target_every", minimum=0)
        _require(isinstance(self.env, str) and self.env, "env", "must be a task name such as FetchPush")
        for section in SECTIONS:
            try:
                getattr(self, section).validate()
            except ValueError as e:
                raise ConfigError(f"{section}: {e}") from e
        capacity = self.replay.capacity
        _require(
            self.batch_size <= capacity,
            "batch_size",
            f"{self.batch_size} is larger than the buffer can hold (replay.capacity = {capacity}); "
            "lower batch_size or raise replay.capacity",
        )
        seen = set()
        for key, values in self.sweep:
            _require(key not in seen, "sweep", f"{key!r} is swept twice; give all its values in one --sweep")
            seen.add(key)
            if key not in TRACED_KEYS:
                hint = (
                    f"{key!r} is shape-defining (static): it cannot be swept under vmap; "
                    "run one separate run per value (--set KEY=VALUE)"
                    if key in STATIC_KEYS
                    else f"unknown key {key!r}; sweepable (traced) keys: {sorted(TRACED_KEYS)}"
                )
                raise ConfigError(f"invalid value for 'sweep': {hint}")
            _require(len(values) >= 1, "sweep", f"{key!r} needs at least one value")
            _require(len(set(values)) == len(values), "sweep", f"{key!r} repeats a value: {list(values)}")
        for label, hp in point_hparams(self):
            for section, (_, traced_cls) in SECTIONS.items():
                if traced_cls is not None and hasattr(traced_cls, "validate"):
                    try:
                        getattr(hp, section).validate()
                    except ValueError as e:
                        raise ConfigError(f"{section}{' (sweep point ' + label + ')' if label else ''}: {e}") from e

    def validate_for_env(self, episode_length: int) -> None:
        """Checks what depends on the task: one add must fit into the buffer.

        Args:
          episode_length: the task's ``T``.

        Raises:
          ConfigError: the buffer cannot hold one cycle's episodes.
        """
        need = self.num_envs * episode_length
        _require(
            self.replay.capacity >= need,
            "replay.capacity",
            f"{self.replay.capacity} transitions cannot hold one cycle of {self.num_envs} envs x "
            f"{episode_length} steps = {need}; raise replay.capacity or lower num_envs",
        )

    def validate_devices(self, num_devices: int) -> tuple[int, int]:
        """Checks that the runs, or each run's env batches, divide over the devices.

        The runs (sweep points x seeds) are split over the devices. When they
        are fewer than the devices, each run gets ``num_devices // num_runs``
        devices, over which its rollouts' env batches (``num_envs`` training
        envs, ``eval_episodes`` test episodes) are split.

        Args:
          num_devices: devices the run is to use.

        Returns:
          ``(run_devices, env_devices)``, the shape of the device mesh: devices
          the runs are split over, and devices each run's env batches are split over.

        Raises:
          ConfigError: the runs divide neither over nor into ``num_devices``, or an
            env batch does not divide over the devices of a run; the message names
            the device counts that would work.
        """
        problem = self._device_problem(num_devices)
        if problem:
            fits = ", ".join(str(n) for n in range(1, num_devices) if not self._device_problem(n))
            raise ConfigError(f"{problem}, or --devices {fits}")
        runs = self.num_runs
        return (num_devices, 1) if runs >= num_devices else (runs, num_devices // runs)

    def _device_problem(self, num_devices: int) -> str | None:
        """Why the run cannot use ``num_devices`` devices (a ``validate_devices`` message), or None."""
        runs = self.num_runs
        what = f"{self.seeds} seed{'s' * (self.seeds != 1)}"
        if self.sweep:
            what = f"{runs} runs ({self.num_points} sweep points x {what})"
        if runs % num_devices and num_devices % runs:
            return (
                f"invalid value for 'seeds': {what} divide neither over nor into the {num_devices} devices; "
                f"use a number of runs that is a multiple or a divisor of {num_devices}"
            )
        per_run = max(num_devices // runs, 1)
        for name in ("num_envs", "eval_episodes"):
            value = getattr(self, name)
            if value % per_run:
                return (
                    f"invalid value for {name!r}: {value} does not divide over the {per_run} devices of each run "
                    f"({num_devices} devices for {what}); use a multiple of {per_run}"
                )
        return None


_POSITIVE_INTS = (
    "num_envs",
    "seeds",
    "epochs",
    "cycles_per_epoch",
    "updates_per_cycle",
    "batch_size",
    "eval_episodes",
    "checkpoint_every",
)
_TOP_STATIC = (*_POSITIVE_INTS, "env", "seed", "target_every", "description")


def _require(cond: bool, key: str, message: str) -> None:
    if not cond:
        raise ConfigError(f"invalid value for {key!r}: {message}")


def _require_int(value: Any, key: str, minimum: int) -> None:
    _require(
        isinstance(value, int) and not isinstance(value, bool),
        key,
        f"must be an integer, got {value!r}",
    )
    _require(value >= minimum, key, f"must be >= {minimum}, got {value}")


def _fields(cls: type | None) -> dict[str, dataclasses.Field]:
    return {} if cls is None else {f.name: f for f in dataclasses.fields(cls) if f.init}


def _build_keys() -> tuple[frozenset[str], frozenset[str]]:
    static, traced = set(_TOP_STATIC), set()
    for section, (static_cls, traced_cls) in SECTIONS.items():
        s, t = set(_fields(static_cls)), set(_fields(traced_cls))
        both = s & t
        if both:
            raise TypeError(f"{section}: fields {sorted(both)} are both static and traced")
        static |= {f"{section}.{n}" for n in s}
        traced |= {f"{section}.{n}" for n in t}
    return frozenset(static), frozenset(traced)


STATIC_KEYS, TRACED_KEYS = _build_keys()


# ---------------------------------------------------------------- coercion

_INT_RE = re.compile(r"^[+-]?\d+$")


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Converts a JSON or command-line value to the field type ``hint`` (bool, int, float or str).

    Raises:
      ConfigError: the value does not convert.
      TypeError: a field of another type (the command line could not set it).
    """
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ConfigError(f"invalid value for {key!r}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, str) and _INT_RE.match(value))):
            raise ConfigError(f"invalid value for {key!r}: must be an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool):
            raise ConfigError(f"invalid value for {key!r}: must be a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"invalid value for {key!r}: must be a number, got {value!r}") from None
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"invalid value for {key!r}: must be a string, got {value!r}")
        return value
    raise TypeError(f"config field {key!r} has type {hint!r}; only bool, int, float and str fields can be configured")


def _literal(text: str) -> Any:
    """Parses a command-line value of unknown type: JSON if it parses, else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _traced(value: Any, key: str) -> float:
    return _coerce(value, float, key)


# ---------------------------------------------------------------- dict <-> Config


def from_dict(data: Mapping[str, Any]) -> Config:
    """Builds and validates a ``Config`` from its nested-dict form.

    Missing fields take the dataclass defaults; values may be JSON values or
    command-line strings, converted to each field's type.

    Raises:
      ConfigError: an unknown key, a value of the wrong type, or a failed check.
    """
    data = dict(data)
    known = set(_TOP_STATIC) | set(SECTIONS) | {"env_overrides", "sweep"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown}; valid top-level keys: {sorted(known)}")
    hints = typing.get_type_hints(Config)
    top = {}
    for name in _TOP_STATIC:
        if name in data:
            top[name] = _coerce(data[name], hints[name], name)
    missing = [n for n in _TOP_STATIC if n not in top and Config.__dataclass_fields__[n].default is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"missing key(s) {missing}; set them in the preset or with --set KEY=VALUE")
    env_overrides = data.get("env_overrides", {}) or {}
    if not isinstance(env_overrides, Mapping):
        raise ConfigError(f"invalid value for 'env_overrides': expected a mapping, got {env_overrides!r}")
    static, traced = {}, {}
    for section, (static_cls, traced_cls) in SECTIONS.items():
        values = data.get(section, {}) or {}
        if not isinstance(values, Mapping):
            raise ConfigError(f"invalid value for {section!r}: expected a mapping of its fields, got {values!r}")
        s_fields, t_fields = _fields(static_cls), _fields(traced_cls)
        bad = sorted(set(values) - set(s_fields) - set(t_fields))
        if bad:
            raise ConfigError(
                f"unknown key(s) {[f'{section}.{b}' for b in bad]}; valid: "
                f"{sorted(f'{section}.{n}' for n in (*s_fields, *t_fields))}"
            )
        s_hints = typing.get_type_hints(static_cls)
        kwargs = {n: _coerce(v, s_hints[n], f"{section}.{n}") for n, v in values.items() if n in s_fields}
        try:
            static[section] = static_cls(**kwargs)
        except TypeError as e:
            raise ConfigError(f"{section}: {e}; set the missing field with --set {section}.FIELD=VALUE") from e
        if traced_cls is not None:
            kw = {}
            for n, f in t_fields.items():
                if n in values:
                    kw[n] = _traced(values[n], f"{section}.{n}")
                elif f.default is not dataclasses.MISSING:
                    kw[n] = float(f.default)
                else:
                    raise ConfigError(f"missing traced key '{section}.{n}'; set it in the preset or with --set")
            traced[section] = traced_cls(**kw)
    sweep = data.get("sweep", {}) or {}
    if not isinstance(sweep, Mapping):
        raise ConfigError(f"invalid value for 'sweep': expected {{key: [values]}}, got {sweep!r}")
    sweep_items = []
    for key, values in sweep.items():
        if isinstance(values, str):
            values = [v for v in values.split(",") if v.strip()]
        if not isinstance(values, (list, tuple)):
            raise ConfigError(f"invalid value for 'sweep': {key!r} needs a list of values, got {values!r}")
        sweep_items.append((key, tuple(_traced(v, f"sweep {key}") for v in values)))
    config = Config(
        **top,
        env_overrides=tuple(sorted(env_overrides.items())),
        replay=static["replay"],
        network=static["network"],
        ddpg=static["ddpg"],
        hparams=HParams(**traced),
        sweep=tuple(sweep_items),
    )
    config.validate()
    return config


def to_dict(config: Config) -> dict[str, Any]:
    """The nested-dict (JSON) form of ``config``; ``from_dict`` inverts it."""
    out: dict[str, Any] = {name: getattr(config, name) for name in _TOP_STATIC}
    out["env_overrides"] = dict(config.env_overrides)
    for section in SECTIONS:
        values = {n: getattr(getattr(config, section), n) for n in _fields(SECTIONS[section][0])}
        traced = getattr(config.hparams, section, None)
        if traced is not None:
            values.update({n: float(getattr(traced, n)) for n in _fields(SECTIONS[section][1])})
        out[section] = values
    out["sweep"] = {k: list(v) for k, v in config.sweep}
    return out


def dumps(config: Config) -> str:
    """``config`` as indented JSON (what a run saves as ``config.json``)."""
    return json.dumps(to_dict(config), indent=2, sort_keys=False)


def describe(config: Config) -> str:
    """A readable listing of the resolved config, one ``key = value`` a line, traced keys marked."""
    lines = []
    for key, value in flatten(to_dict(config)):
        mark = "  (traced)" if key in TRACED_KEYS else ""
        lines.append(f"  {key} = {json.dumps(value)}{mark}")
    return "\n".join(lines)


def flatten(data: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """``(dotted key, value)`` pairs of a config dict; env overrides as ``env.KEY``."""
    out = []
    for name, value in data.items():
        if name == "env_overrides":
            out += [(f"env.{k}", v) for k, v in value.items()]
        elif name in SECTIONS:
            out += [(f"{name}.{k}", v) for k, v in value.items()]
        else:
            out.append((name, value))
    return out


# ---------------------------------------------------------------- presets and overrides


def field_defaults() -> dict[str, Any]:
    """``{"network.norm": "post", ...}``: every section field's default, by its dotted key.

    A config saved before a field existed was run with that field's default, so a saved config that lacks the
    key is compared as if it held the default (``phes_jax.run.differences``).
    """
    out = {}
    for section, classes in SECTIONS.items():
        for cls in classes:
            for name, field in _fields(cls).items():
                if field.default is not dataclasses.MISSING:
                    out[f"{section}.{name}"] = field.default
    return out


def load_preset(name: str) -> dict[str, Any]:
    """Reads a preset by experiment name (``E0`` ... ``baselines``, ``cpu``) or JSON path.

    Raises:
      ConfigError: unknown experiment or unreadable file.
    """
    path = Path(name) if name.endswith(".json") else PRESET_DIR / f"{name}.json"
    if not path.is_file():
        raise ConfigError(f"unknown experiment {name!r}; choose one of {list(EXPERIMENTS)} or give a preset .json path")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"preset {path} is not valid JSON: {e}") from e


def cpu_preset_files(env: str, exp: str = "E0") -> list[Path]:
    """The files of the CPU default of ``env`` trained as ``exp``, in the order they apply: ``cpu.json``, then the
    task's own ``cpu_<env>.json``, then the experiment's own schedule of that task, ``cpu_<env>_<exp>.json``, each
    where there is one (``exp`` a preset path: no experiment's file)."""
    names = [f"{CPU_PRESET}_{env}"] + ([f"{CPU_PRESET}_{env}_{exp}"] if exp in EXPERIMENTS else [])
    return [PRESET_DIR / f"{CPU_PRESET}.json"] + [p for p in (PRESET_DIR / f"{n}.json" for n in names) if p.is_file()]


def cpu_preset_scope(path: Path) -> tuple[str, str | None]:
    """The task and the experiment (``None``: every experiment) that a ``cpu_<env>.json`` or
    ``cpu_<env>_<exp>.json`` preset of ``cpu_preset_files`` applies to."""
    env, _, exp = path.stem.removeprefix(f"{CPU_PRESET}_").partition("_")
    return env, exp or None


def cpu_preset(env: str, exp: str = "E0") -> dict[str, Any]:
    """The CPU default of ``env`` trained as ``exp``: the files of ``cpu_preset_files`` merged in their order.

    Raises:
      ConfigError: an unreadable preset file.
    """
    data: dict[str, Any] = {}
    for path in cpu_preset_files(env, exp):
        data = merge(data, load_preset(str(path)))
    return data


def merge(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``overlay`` applied; nested mappings merge key by key."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) and key != "sweep":
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_assignment(text: str) -> tuple[str, str]:
    """Splits ``KEY=VALUE``.

    Raises:
      ConfigError: no ``=`` or an empty key.
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def set_key(data: Mapping[str, Any], key: str, value: Any) -> dict[str, Any]:
    """Returns ``data`` with dotted ``key`` set to ``value``.

    Raises:
      ConfigError: ``key`` is no config key.
    """
    if key.startswith("env."):
        return merge(data, {"env_overrides": {key[4:]: _literal(value) if isinstance(value, str) else value}})
    if key not in STATIC_KEYS and key not in TRACED_KEYS:
        raise ConfigError(f"unknown option {key!r}; valid keys: {sorted(STATIC_KEYS | TRACED_KEYS)} or env.KEY")
    if "." in key:
        section, name = key.split(".", 1)
        return merge(data, {section: {name: value}})
    return merge(data, {key: value})


def set_sweep(data: Mapping[str, Any], key: str, values: Sequence[Any]) -> dict[str, Any]:
    """Returns ``data`` with a sweep over ``key`` (a traced key) added."""
    sweep = dict(data.get("sweep", {}) or {})
    if key in sweep:
        raise ConfigError(f"invalid value for 'sweep': {key!r} is swept twice; give all its values in one --sweep")
    sweep[key] = list(values)
    return {**data, "sweep": sweep}


# ---------------------------------------------------------------- the traced grid


def point_hparams(config: Config) -> list[tuple[str, HParams]]:
    """One ``(label, HParams)`` per sweep grid point, in grid order.

    The label is ``""`` without a sweep, else ``key=value`` pairs joined by ``,``.
    """
    keys = [k for k, _ in config.sweep]
    points = []
    for combo in itertools.product(*(v for _, v in config.sweep)):
        hp = config.hparams
        for key, value in zip(keys, combo):
            section, name = key.split(".", 1)
            hp = hp.replace(**{section: getattr(hp, section).replace(**{name: value})})
        label = ",".join(f"{k}={v:g}" for k, v in zip(keys, combo))
        points.append((label, hp))
    return points


def batched_hparams(config: Config) -> HParams:
    """Traced hyperparameters of every run, stacked as float32 ``[num_points * seeds]``.

    Run ``r`` is grid point ``r // seeds`` with seed index ``r % seeds``.
    """
    runs = [hp for _, hp in point_hparams(config) for _ in range(config.seeds)]
    return jax.tree.map(lambda *xs: jnp.asarray(xs, jnp.float32), *runs)


# ---------------------------------------------------------------- help text


def attribute_docs(cls: type | None) -> dict[str, str]:
    """``name -> text`` from the ``Attributes:`` section of a Google-style docstring."""
    if cls is None or not cls.__doc__:
        return {}
    docs, current, active = {}, None, False
    for line in cls.__doc__.splitlines():
        stripped = line.strip()
        if stripped == "Attributes:":
            active = True
            continue
        if not active:
            continue
        if stripped.endswith(":") and " " not in stripped:
            break
        m = re.match(r"^(\w+)(?: \([^)]*\))?: (.*)$", stripped)
        if m:
            current = m.group(1)
            docs[current] = m.group(2)
        elif current and stripped:
            docs[current] += " " + stripped
    return docs


def key_help(defaults: Mapping[str, Any]) -> list[tuple[str, Any, bool, str]]:
    """``(key, default, traced, meaning)`` for every config key, defaults from ``defaults``; a section field that
    ``defaults`` leaves out (``network.mlp_hidden``, which a preset of a kind without an MLP half need not set) is
    listed with the field's default, after its section's other keys."""
    docs = {k: v for k, v in attribute_docs(Config).items()}
    for section, (static_cls, traced_cls) in SECTIONS.items():
        docs.update({f"{section}.{n}": d for n, d in attribute_docs(static_cls).items()})
        docs.update({f"{section}.{n}": d for n, d in attribute_docs(traced_cls).items()})
    data = dict(defaults)
    for key, value in field_defaults().items():
        section, name = key.split(".", 1)
        if section in data and name not in data[section]:
            data[section] = {**data[section], name: value}
    rows = []
    for key, value in flatten(data):
        if key == "sweep" or key.startswith("env."):
            continue
        if key == "description":
            value = "(text)"
        rows.append((key, value, key in TRACED_KEYS, docs.get(key, "")))
    return rows


__all__ = [
    "CPU_PRESET",
    "cpu_preset",
    "cpu_preset_files",
    "cpu_preset_scope",
    "EXPERIMENTS",
    "PRESET_DIR",
    "STATIC_KEYS",
    "attribute_docs",
    "TRACED_KEYS",
    "Config",
    "ConfigError",
    "HParams",
    "batched_hparams",
    "describe",
    "dumps",
    "flatten",
    "from_dict",
    "key_help",
    "load_preset",
    "merge",
    "parse_assignment",
    "point_hparams",
    "set_key",
    "set_sweep",
    "to_dict",
]
