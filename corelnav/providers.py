"""Wiring: which provider answers which kind of model request, and where an LLM endpoint comes from.

Endpoints and key variables are the user's, never a log's (DESIGN.md, issue 11). A log
received from someone else embeds a mission whose ``models.llm`` names a ``base_url``
and an ``api_key_env``: honouring them would let the log send any environment variable
to any URL. So:

* ``run MISSION`` (and ``live``/``ingest``): the mission file is the user's own input and
  may name them; ``--llm-url``/``--llm-key-env``/``--llm-model``, the environment and the
  user config file override it (:func:`resolve_llm` with ``trusted=True``).
* ``whatif LOG`` (anything that starts from a log): the logged ``base_url`` and
  ``api_key_env`` are ignored; the endpoint comes from the command line, the
  environment or the user config file only (``trusted=False``). Without one, the LLM
  kinds get an :class:`UnconfiguredLLM`, which answers nothing and raises
  :class:`~engine.mission.ModelConfigError` (exit 2, naming the model kind and what to
  set) the first time the fork needs an answer the parent log does not hold. A fork
  served wholly from the parent log, or one whose mission uses the offline geometric
  verifier and rule parser, needs no configuration.
* ``replay``: builds no gateway at all (``engine/replay.py`` never calls a model), and
  :func:`build_gateway` in ``replay`` or ``whatif`` mode never takes an endpoint from
  the spec it is given.

Precedence, field by field: command line, then environment (``CORELNAV_LLM_URL``,
``CORELNAV_LLM_KEY_ENV``, ``CORELNAV_LLM_MODEL``), then the user config file
(:func:`config_path`: ``$XDG_CONFIG_HOME/corelnav/models.toml``, by default
``~/.config/corelnav/models.toml``), then — for ``run`` only — the mission file::

    # ~/.config/corelnav/models.toml
    [llm]
    url = "https://dashscope.aliyuncs.com/compatible-mode/v1"   # the /v1 base, no key in it
    key_env = "DASHSCOPE_API_KEY"    # the *name* of the variable holding the key
    model = "qwen3-vl-plus"
    # optional tuning: timeout_s, max_retries, backoff_s, max_requests_per_minute

The key itself is never in a file corelnav reads nor in its log: only the name of the
environment variable that holds it. ``model`` may come from a log (it is only a name
sent to the user's own endpoint), and so may the bounded tuning fields.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from engine.events.types import ModelResponded
from engine.gateway import Gateway, GatewayMode, Provider, ProviderAnswer, RecordedAnswer
from engine.mission import LLMSpec, Mission, ModelConfigError, ModelsSpec

ENV_URL: Final = "CORELNAV_LLM_URL"
ENV_KEY_ENV: Final = "CORELNAV_LLM_KEY_ENV"
ENV_MODEL: Final = "CORELNAV_LLM_MODEL"
#: the model kinds an LLM can serve: (ModelsSpec field, request kind)
LLM_ROLES: Final = (("verifier", "verify_relation"), ("parser", "parse_instruction"), ("planner", "assign_frontiers"))
_TUNING: Final = ("timeout_s", "max_retries", "backoff_s", "max_requests_per_minute")
_CONFIG_KEYS: Final = frozenset({"url", "key_env", "model", *_TUNING})
_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class _FromMission:
    """Sentinel of :func:`build_gateway`: the LLM endpoint of the spec (live mode only)."""


FROM_MISSION: Final = _FromMission()


def config_path(environ: Mapping[str, str] | None = None) -> Path:
    """The user's model config file: ``$XDG_CONFIG_HOME/corelnav/models.toml`` (``~/.config``)."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_CONFIG_HOME") or str(Path(env.get("HOME") or Path.home()) / ".config")
    return Path(base) / "corelnav" / "models.toml"


@dataclass(frozen=True)
class UserLLM:
    """What the user configured (command line, environment, config file); ``where`` says where from."""

    url: str | None = None
    key_env: str | None = None
    model: str | None = None
    tuning: dict[str, Any] = field(default_factory=dict)
    where: dict[str, str] = field(default_factory=dict)


def _read_config(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except OSError as e:
        raise ModelConfigError(f"{path}: cannot read the model config ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ModelConfigError(f"{path}: not valid TOML ({e})") from None
    import tomllib  # here: most users have no config file, and the parser is 10 ms of a start

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ModelConfigError(f"{path}: not valid TOML ({e})") from None
    llm = data.get("llm", {})
    if not isinstance(llm, dict):
        raise ModelConfigError(f"{path}: [llm] must be a table")
    for k in llm:
        if k in ("key", "api_key", "token", "password"):
            raise ModelConfigError(f"{path}: field 'llm.{k}': keys are never read from a file; name the variable that holds it with key_env")
        if k not in _CONFIG_KEYS:
            raise ModelConfigError(f"{path}: field 'llm.{k}': unknown (expected some of: {', '.join(sorted(_CONFIG_KEYS))})")
    return llm


def user_llm(url: str | None = None, key_env: str | None = None, model: str | None = None,
             environ: Mapping[str, str] | None = None, path: Path | None = None) -> UserLLM:
    """The user's LLM settings: command line over environment over the config file."""
    env = os.environ if environ is None else environ
    cfg_path = path or config_path(env)
    cfg = _read_config(cfg_path)
    got: dict[str, str | None] = {}
    where: dict[str, str] = {}
    for name, cli_value, env_name in (("url", url, ENV_URL), ("key_env", key_env, ENV_KEY_ENV), ("model", model, ENV_MODEL)):
        option = "--llm-" + name.replace("_", "-")
        for value, source in ((cli_value, option), (env.get(env_name), env_name), (cfg.get(name), f"{cfg_path} llm.{name}")):
            if value is not None and str(value).strip():
                got[name], where[name] = str(value).strip(), source
                break
        else:
            got[name] = None
    if got["url"] is not None and not re.match(r"(?i)^https?://[^/\s]+", got["url"]):
        raise ModelConfigError(f"{where['url']}: expected an http:// or https:// URL of an OpenAI-compatible /v1 endpoint")
    if got["key_env"] is not None and not _ENV_NAME.match(got["key_env"]):
        raise ModelConfigError(f"{where['key_env']}: expected the name of an environment variable (letters, digits, _), not a key")
    tuning: dict[str, Any] = {k: cfg[k] for k in _TUNING if k in cfg}
    return UserLLM(url=got["url"], key_env=got["key_env"], model=got["model"], tuning=tuning, where=where)


def llm_roles(spec: ModelsSpec) -> list[tuple[str, str]]:
    """(model kind, request kind) of every kind this mission asks an LLM."""
    return [(role, kind) for role, kind in LLM_ROLES if getattr(spec, role) == "llm"]


def resolve_llm(spec: LLMSpec, user: UserLLM, trusted: bool) -> LLMSpec | None:
    """The endpoint to call, or None where the user configured none.

    ``spec`` is the mission's (``trusted``: a mission file the user gave) or a log's (not
    trusted: its ``base_url`` and ``api_key_env`` are never used; its model name and
    bounded tuning are).
    """
    url = user.url or (spec.base_url if trusted else None)
    if url is None:
        return None
    key_env = user.key_env or (spec.api_key_env if trusted else LLMSpec.model_fields["api_key_env"].default)
    update: dict[str, Any] = {"base_url": url, "api_key_env": key_env, "model": user.model or spec.model, **user.tuning}
    try:
        return LLMSpec.model_validate({**spec.model_dump(), **update})
    except ValueError as e:
        raise ModelConfigError(f"LLM settings: {str(e).splitlines()[0]}") from None


def llm_for_run(mission: Mission, url: str | None = None, key_env: str | None = None,
                model: str | None = None) -> tuple[Mission, LLMSpec | None]:
    """``run MISSION``: the endpoint (options, environment, config file, else the mission's)
    and the mission as it is logged (naming that endpoint, any URL password masked).
    None, and the mission unchanged, where the mission asks no LLM."""
    if not llm_roles(mission.models):
        return mission, None
    llm = resolve_llm(mission.models.llm, user_llm(url, key_env, model), trusted=True)
    if llm is None:  # pragma: no cover - a trusted spec always names one
        return mission, None
    return mission.model_copy(update={"models": with_llm(mission.models, public_llm(llm))}), llm


def llm_for_log(models: ModelsSpec, url: str | None = None, key_env: str | None = None,
                model: str | None = None) -> LLMSpec | None:
    """``whatif LOG``: the user's endpoint (options, environment, config file), never the
    log's; None where the user configured none or the logged mission asks no LLM."""
    if not llm_roles(models):
        return None
    return resolve_llm(models.llm, user_llm(url, key_env, model), trusted=False)


def public_llm(spec: LLMSpec) -> LLMSpec:
    """The spec as it may be logged: any password or key in the URL masked."""
    from adapters.models.llm import scrub

    return spec.model_copy(update={"base_url": scrub(spec.base_url)})


def with_llm(spec: ModelsSpec, llm: LLMSpec) -> ModelsSpec:
    return spec.model_copy(update={"llm": llm})


class UnconfiguredLLM:
    """Stands in for an LLM the user did not configure: answers nothing, says what to set."""

    name = "llm"
    deterministic = False

    def __init__(self, role: str, kind: str) -> None:
        self.role, self.kind = role, kind

    def handles(self, kind: str) -> bool:
        return kind == self.kind

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer:
        raise ModelConfigError(
            f"the {self.role} (models.{self.role} = llm) needs a new {kind} answer that the log does not hold, and no LLM "
            f"endpoint is configured (a log's own is never used): give --llm-url URL [--llm-key-env VAR], "
            f"or set {ENV_URL} [{ENV_KEY_ENV}], or [llm] url in {config_path()}"
        )


def build_providers(spec: ModelsSpec, llm: LLMSpec | None | _FromMission = FROM_MISSION) -> list[Provider]:
    """The providers of ``spec``; the LLM kinds call ``llm`` (``spec.llm`` by default),
    or get an :class:`UnconfiguredLLM` where ``llm`` is None."""
    from corelnav.extras import require

    if spec.embedder == "minilm":
        require("sim", why="the mission's embedder is minilm; models.embedder 'hash' needs none")
    from adapters.models.embedders import HashingEmbedder, MiniLMEmbedder
    from adapters.models.geometric import GeometricVerifier
    from adapters.models.parser import RuleParser

    endpoint = spec.llm if isinstance(llm, _FromMission) else llm
    providers: list[Provider] = []
    embedder = MiniLMEmbedder() if spec.embedder == "minilm" else HashingEmbedder()
    providers.append(embedder)
    for role, kind in llm_roles(spec):
        if endpoint is None:
            providers.append(UnconfiguredLLM(role, kind))
            continue
        from adapters.models.llm import LLMParser, LLMPlanner, LLMVerifier

        kinds: dict[str, type[LLMVerifier | LLMParser | LLMPlanner]] = {"verifier": LLMVerifier, "parser": LLMParser, "planner": LLMPlanner}
        providers.append(kinds[role](endpoint))
    if spec.verifier == "geometric":
        providers.append(GeometricVerifier())
    if spec.parser == "rules":
        providers.append(RuleParser())
    if spec.planner == "standin":
        from adapters.models.planner import StandInPlanner

        providers.append(StandInPlanner(embedder.embed))
    return providers


def warm_embedder(name: str) -> None:
    """Load embedder ``name``'s model in this process now (a bench worker's initializer).

    The model lives for the process (``MiniLMEmbedder`` shares it between instances), so
    every gateway this process builds later answers without loading anything.
    """
    if name != "minilm":
        return  # the hashing embedder has nothing to load
    from corelnav.extras import require

    require("sim", why="the mission's embedder is minilm; models.embedder 'hash' needs none")
    from adapters.models.embedders import MiniLMEmbedder

    MiniLMEmbedder.warm()


def build_gateway(spec: ModelsSpec, mode: GatewayMode = "live", recorded: Sequence[ModelResponded | RecordedAnswer] | None = None,
                  llm: LLMSpec | None | _FromMission = FROM_MISSION) -> Gateway:
    """The gateway of ``spec``. ``llm``: the endpoint of the LLM kinds; by default the
    spec's own in ``live`` mode (a mission the user gave) and *none* in ``replay`` and
    ``whatif`` mode, whose spec comes from a log."""
    if isinstance(llm, _FromMission) and mode != "live":
        llm = None
    return Gateway(build_providers(spec, llm), mode=mode, recorded=recorded or [])


def models_info(spec: ModelsSpec) -> dict[str, Any]:
    """What the log records about providers (never credentials: a URL's password or key is masked)."""
    info: dict[str, Any] = {"embedder": spec.embedder, "verifier": spec.verifier, "parser": spec.parser, "planner": spec.planner}
    if llm_roles(spec):
        info["llm"] = {"base_url": public_llm(spec.llm).base_url, "model": spec.llm.model}
    return info
