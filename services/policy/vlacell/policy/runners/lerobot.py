"""The ``lerobot`` runner: a LeRobot pretrained policy directory (SmolVLA first-class; ACT, diffusion) that
returns one whole action chunk per observation.

Loading mirrors LeRobot 0.6.1's own ``--policy.path`` path (``lerobot.rollout.configs.RolloutConfig`` and
``lerobot.rollout.context.build_rollout_context``): ``PreTrainedConfig.from_pretrained(path, cli_overrides=...)``
with the device as an override, ``get_policy_class(type).from_pretrained(path, config=cfg)``, ``.to(device)``,
``.eval()``, then ``make_pre_post_processors(cfg, pretrained_path=path, preprocessor_overrides={
"device_processor": {"device": ...}})``. Only safetensors and JSON are read (no pickle).

Inference mirrors LeRobot's RTC engine (``lerobot.rollout.inference.rtc``), which also wants whole chunks:
``prepare_observation_for_inference`` (uint8 HWC -> float [0, 1] CHW, batch dim, device), the preprocessor,
``policy.predict_action_chunk``, the postprocessor; not ``select_action``'s one-step queue.

Randomness: call ``k`` (0-based since :meth:`LeRobotRunner.load` / :meth:`LeRobotRunner.reset`) runs under
``torch.manual_seed(seed + k)`` inside ``torch.random.fork_rng`` (the process-wide generators are left as they
were), so the same seed and observations give the same chunks. Threading: see
:mod:`vlacell.policy.runners.base` (one thread at a time; ``infer`` blocks for the whole chunk).
"""

from __future__ import annotations

import json
import logging
import secrets
import time
from collections import deque
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field

from vlacell.contracts.conventions import Conventions, ConventionsError
from vlacell.policy.features import (
    FeatureMapping,
    FeatureMismatchError,
    dataset_fps,
    feature_summary,
    find_conventions,
)
from vlacell.policy.runners.base import (
    PolicyInput,
    PolicyOutput,
    PolicyRunner,
    RunnerConfig,
    RunnerError,
    register_runner,
)

if TYPE_CHECKING:
    import torch

log = logging.getLogger(__name__)

DEFAULT_STEP_PERIOD_S = 1.0 / 30.0
_EWMA_ALPHA = 0.2


def resolve_device(requested: str) -> str:
    """``auto`` -> ``cuda`` if available, then ``mps``, then ``cpu``. Raises :class:`RunnerError` for an explicit
    device that this machine does not have."""
    import torch

    available = {"cuda": torch.cuda.is_available(), "mps": torch.backends.mps.is_available(), "cpu": True}
    if requested == "auto":
        return next(name for name, ok in available.items() if ok)
    if not available.get(requested, False):
        raise RunnerError(f"device {requested!r} was requested but is not available on this machine")
    return requested


class LeRobotRunner(PolicyRunner):
    """A LeRobot policy behind the runner interface. Not thread-safe: one caller at a time."""

    def __init__(self, config: LeRobotConfig) -> None:
        """Store the configuration; nothing is loaded until :meth:`load`."""
        self.config = config
        self._policy: Any = None  # the LeRobot objects (untyped)
        self._pre: Any = None
        self._post: Any = None
        self._cfg: Any = None
        self._device = "cpu"
        self._seed = 0
        self._calls = 0
        self._history: deque[dict[str, torch.Tensor]] = deque()
        self._stats: dict[str, float | int | None] = {"last_ms": None, "ewma_ms": None, "count": 0}
        self._step_period_s = DEFAULT_STEP_PERIOD_S
        self._warned_sizes: set[str] = set()
        self._load_s = 0.0
        self._warmup_ms: float | None = None
        self._conventions: Conventions | None = None
        self._conventions_path: Path | None = None
        #: the mapping in use once loaded: the configured one, or the checkpoint's own cameras if only those fit
        self.active_mapping: FeatureMapping = config.mapping

    @property
    def loaded(self) -> bool:
        """Whether :meth:`load` has completed."""
        return self._policy is not None

    def load(self) -> None:
        """Load config, weights and processors, check the mapping, warm up (idempotent).

        Raises :class:`RunnerError` for a missing or unreadable checkpoint, an unavailable device, and
        :class:`~vlacell.policy.features.FeatureMismatchError` (a RunnerError) naming every mismatching feature.
        """
        if self.loaded:
            return
        import torch
        from lerobot.policies import get_policy_class, make_pre_post_processors  # type: ignore[import-untyped]

        started = time.perf_counter()
        path = self.config.policy_path.expanduser().resolve()
        device = resolve_device(self.config.device)
        if self.config.threads is not None:
            torch.set_num_threads(self.config.threads)
        cfg = self._read_config(path, device)
        self.active_mapping = self._fitting_mapping(path, cfg)
        self._read_conventions(path)
        names = getattr(cfg, "action_feature_names", None)
        if names and tuple(names) != self.active_mapping.actions:
            raise RunnerError(
                f"action names {self.active_mapping.actions} differ from the checkpoint's {names}"
            )
        if cfg.use_peft:
            raise RunnerError(f"{path} is a PEFT adapter; merge it into a full policy directory first")
        try:
            policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
            policy.to(device)
            policy.eval()
            self._pre, self._post = make_pre_post_processors(
                cfg, pretrained_path=str(path), preprocessor_overrides=self._processor_overrides(path, device)
            )
        except (OSError, ValueError, RuntimeError, KeyError, ImportError) as exc:  # e.g. no diffusers
            raise RunnerError(f"cannot load the {cfg.type} policy in {path}: {exc}") from exc
        if self.config.vlm_dtype == "bfloat16":
            if cfg.type == "smolvla":
                policy.model.vlm_with_expert.vlm.to(dtype=torch.bfloat16)
            else:
                log.info("vlm_dtype=bfloat16 ignored: the %s policy has no VLM backbone", cfg.type)
        self._policy, self._cfg, self._device = policy, cfg, device
        self._seed = self.config.seed if self.config.seed is not None else secrets.randbits(31)
        fps = dataset_fps(path)
        self._step_period_s = self.config.step_period_s or (1.0 / fps if fps else DEFAULT_STEP_PERIOD_S)
        self._load_s = time.perf_counter() - started
        if self.config.warmup:
            try:
                self._warmup_ms = self._infer(self.active_mapping.zeros(self._cfg.input_features))[1]
            except RunnerError:
                self.close()
                raise
        self.reset()
        log.info(
            "loaded %s policy from %s on %s (load %.1f s, warm-up %s ms, seed %d)",
            cfg.type, path, device, self._load_s, self._warmup_ms and round(self._warmup_ms), self._seed,
        )  # fmt: skip

    def infer(self, observation: PolicyInput) -> PolicyOutput:
        """The whole chunk for ``observation``: float32 (T, D) in the checkpoint's action order.

        Raises :class:`RunnerError` when not loaded, for missing or malformed images / state, or when the
        policy fails.
        """
        if not self.loaded:
            raise RunnerError("the lerobot runner is not loaded: call load() first")
        actions, elapsed_ms = self._infer(observation)
        ewma = self._stats["ewma_ms"]
        ewma = elapsed_ms if ewma is None else (1 - _EWMA_ALPHA) * float(ewma) + _EWMA_ALPHA * elapsed_ms
        self._stats.update(last_ms=elapsed_ms, ewma_ms=ewma, count=int(self._stats["count"] or 0) + 1)
        return PolicyOutput(actions, self.active_mapping.actions, self._step_period_s)

    def reset(self) -> None:
        """Clear the policy's and processors' per-episode state and restart the seed sequence."""
        self._calls = 0
        self._history.clear()
        for part in (self._policy, self._pre, self._post):
            if part is not None:
                part.reset()

    def info(self) -> dict[str, Any]:
        """Policy type, features, device, dtype, chunk size, step period, seed and latency (ms), JSON-ready."""
        mapping = self.active_mapping
        base: dict[str, Any] = {
            "runner": "lerobot",
            "policy_path": str(self.config.policy_path),
            "loaded": self.loaded,
            "cameras": dict(mapping.cameras),
            "state_names": list(mapping.state),
            "action_names": list(mapping.actions),
        }
        if not self.loaded:
            return base
        cfg = self._cfg
        is_smolvla = cfg.type == "smolvla"
        return base | {
            "input_features": _features_json(cfg.input_features),
            "output_features": _features_json(cfg.output_features),
            "policy_type": cfg.type,
            "device": self._device,
            "dtype": "float32",
            "vlm_dtype": self.config.vlm_dtype if is_smolvla else None,
            "chunk_size": self.chunk_size,
            "n_action_steps": getattr(cfg, "n_action_steps", None),
            "step_period_s": self._step_period_s,
            "seed": self._seed,
            "parameters": sum(p.numel() for p in self._policy.parameters()),
            "load_s": round(self._load_s, 3),
            "warmup_ms": self._warmup_ms,
            "latency_ms": dict(self._stats),
            "conventions": self._conventions.model_dump(mode="json") if self._conventions else None,
            "conventions_file": str(self._conventions_path) if self._conventions_path else None,
        }  # fmt: skip

    @property
    def chunk_size(self) -> int:
        """Actions per chunk (``chunk_size``; ``n_action_steps`` for diffusion). Raises when not loaded."""
        if not self.loaded:
            raise RunnerError("the lerobot runner is not loaded")
        cfg = self._cfg
        return int(
            cfg.n_action_steps if cfg.type == "diffusion" else getattr(cfg, "chunk_size", cfg.n_action_steps)
        )

    def close(self) -> None:
        """Drop the policy and processors (and the CUDA cache)."""
        on_cuda = self._device == "cuda"
        self._policy = self._pre = self._post = self._cfg = None
        if on_cuda:
            import torch

            torch.cuda.empty_cache()

    # --- internals -------------------------------------------------------------------------------------------

    def _read_config(self, path: Path, device: str) -> Any:
        """``PreTrainedConfig.from_pretrained`` with the device (and ``vlm_path``) as CLI overrides, as
        ``lerobot-rollout --policy.path`` does. Raises :class:`RunnerError`."""
        from lerobot.configs import PreTrainedConfig  # type: ignore[import-untyped]

        try:
            policy_type = json.loads((path / "config.json").read_text()).get("type")
            if not (path / "model.safetensors").is_file():
                raise FileNotFoundError("model.safetensors is missing")
            overrides = [f"--device={device}"]
            if self.config.vlm_path is not None and policy_type == "smolvla":
                overrides.append(f"--vlm_model_name={self.config.vlm_path}")
            cfg = PreTrainedConfig.from_pretrained(path, cli_overrides=overrides)
        except Exception as exc:
            raise RunnerError(f"{path} is not a readable LeRobot pretrained policy directory: {exc}") from exc
        cfg.pretrained_path = path
        return cfg

    def _fitting_mapping(self, path: Path, cfg: Any) -> FeatureMapping:
        """The configured mapping if it fits the checkpoint's features; else the cameras the checkpoint's
        conventions file names (the dataset's own), if those fit. Raises the configured mapping's
        :class:`~vlacell.policy.features.FeatureMismatchError` when neither does."""
        mapping = self.config.mapping
        try:
            mapping.validate_against(cfg.input_features, cfg.output_features)
            return mapping
        except FeatureMismatchError as mismatch:
            try:
                found = find_conventions(path)
            except ConventionsError:
                found = None
            if found is None or not found[0].cameras:
                raise mismatch from None
            conventions, where = found
            candidate = mapping.model_copy(update={"cameras": dict(conventions.cameras),
                                                   "state": conventions.state_names,
                                                   "actions": conventions.action_names})  # fmt: skip
            try:
                candidate.validate_against(cfg.input_features, cfg.output_features)
            except FeatureMismatchError:
                raise mismatch from None
            log.warning("the configured feature mapping (the reference's unless given) does not fit %s; using the "
                        "cameras its dataset was exported with (%s): %s", path, where, candidate.cameras)  # fmt: skip
            return candidate

    def _read_conventions(self, path: Path) -> None:
        """The checkpoint's conventions (scales, frame, state), if it or its dataset has them; their state and
        action names must be the mapping's. Raises :class:`RunnerError`."""
        try:
            found = find_conventions(path)
        except ConventionsError as exc:
            raise RunnerError(f"the checkpoint's conventions file is invalid: {exc}") from exc
        if found is None:
            log.warning("%s has no vlacell_conventions.json (nor its dataset): the action scale and state "
                        "convention it was trained with are unknown; the robot's are assumed", path)  # fmt: skip
            self._conventions = self._conventions_path = None
            return
        conventions, where = found
        mapping = self.active_mapping
        problems = []
        if conventions.state_names != mapping.state:
            problems.append(f"state names: the checkpoint's dataset has {list(conventions.state_names)}, the "
                            f"mapping composes {list(mapping.state)}")  # fmt: skip
        if conventions.action_names != mapping.actions:
            problems.append(f"action names: the dataset has {list(conventions.action_names)}, the mapping "
                            f"{list(mapping.actions)}")  # fmt: skip
        if problems:
            raise RunnerError(f"{where} does not fit the feature mapping: " + "; ".join(problems) +
                              " (fix the mapping's state / actions to the dataset's)")  # fmt: skip
        self._conventions, self._conventions_path = conventions, where

    def conventions(self) -> Conventions | None:
        """The checkpoint's conventions file (or its dataset's), read at :meth:`load`; None when it has none."""
        return self._conventions

    def _processor_overrides(self, path: Path, device: str) -> dict[str, Any]:
        """``device_processor`` (and ``tokenizer_processor`` for ``vlm_path``) overrides for the steps present."""
        try:
            saved = json.loads((path / "policy_preprocessor.json").read_text())
            steps = {step["registry_name"] for step in saved["steps"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise RunnerError(f"cannot read {path / 'policy_preprocessor.json'}: {exc}") from exc
        overrides: dict[str, Any] = {}
        if "device_processor" in steps:
            overrides["device_processor"] = {"device": device}
        if self.config.vlm_path is not None and "tokenizer_processor" in steps:
            overrides["tokenizer_processor"] = {"tokenizer_name": str(self.config.vlm_path)}
        return overrides

    def _fit_sizes(self, frame: dict[str, np.ndarray[Any, Any]]) -> None:
        """Each image at the checkpoint's size: resized in place (area interpolation, as ``vlacell export``
        resizes) with ``resize_images``, else :class:`RunnerError` naming the camera, both sizes and the fix."""
        for key, image in list(frame.items()):
            if key == self.active_mapping.state_key:
                continue
            _, expected = feature_summary(self._cfg.input_features)[key]
            height, width = int(expected[1]), int(expected[2])
            if tuple(image.shape[:2]) == (height, width):
                continue
            if not self.config.resize_images:
                raise RunnerError(
                    f"image {key} is {image.shape[1]}x{image.shape[0]} px, the checkpoint takes {width}x{height}: "
                    "set the camera's output size to it, or resize_images=true on the lerobot runner"
                )
            import cv2

            frame[key] = np.ascontiguousarray(
                cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
            )
            if key not in self._warned_sizes:
                self._warned_sizes.add(key)
                log.info("resizing %s from %s to %dx%d (resize_images)", key, image.shape[:2], width, height)

    def _infer(self, observation: PolicyInput) -> tuple[np.ndarray[Any, np.dtype[np.float32]], float]:
        """Run pre -> predict_action_chunk -> post; returns (T, D) float32 actions and the elapsed ms."""
        import torch
        from lerobot.policies.utils import prepare_observation_for_inference  # type: ignore[import-untyped]

        frame = self.active_mapping.frame(observation)
        self._fit_sizes(frame)
        for key, value in frame.items():  # the bus decodes read-only views; torch.from_numpy wants writable
            if isinstance(value, np.ndarray) and not value.flags.writeable:  # arrays (a copy: tens of us)
                frame[key] = value.copy()
        started = time.perf_counter()
        device = torch.device(self._device)
        amp = self._device == "cuda" and self._cfg.use_amp
        forked = [device.index or 0] if device.type == "cuda" else []
        try:
            with torch.inference_mode(), torch.autocast(device_type="cuda") if amp else nullcontext():
                batch = prepare_observation_for_inference(frame, device, observation.task)
                batch = self._with_history(self._pre(batch))
                with torch.random.fork_rng(devices=forked, device_type=device.type):
                    torch.manual_seed(self._seed + self._calls)
                    chunk = self._policy.predict_action_chunk(batch)
                actions = self._post(chunk)
        except (RuntimeError, ValueError, KeyError, IndexError, TypeError) as exc:
            raise RunnerError(f"{self._cfg.type} inference failed: {exc}") from exc
        self._calls += 1
        out = actions.detach().to("cpu", torch.float32).numpy().reshape(-1, len(self.active_mapping.actions))
        if out.shape[0] == 0:
            raise RunnerError(f"{self._cfg.type} returned an empty chunk")
        return np.ascontiguousarray(out, dtype=np.float32), (time.perf_counter() - started) * 1000.0

    def _with_history(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Diffusion wants (B, n_obs_steps, ...) inputs: stack the last observations (the first repeated)."""
        if self._cfg.type != "diffusion":
            return batch
        import torch

        keys = [k for k in self._cfg.input_features if k in batch]
        self._history.append({k: batch[k] for k in keys})
        while len(self._history) > self._cfg.n_obs_steps:
            self._history.popleft()
        steps = [self._history[0]] * (self._cfg.n_obs_steps - len(self._history)) + list(self._history)
        return batch | {k: torch.stack([s[k] for s in steps], dim=1) for k in keys}


def _features_json(features: Any) -> dict[str, Any]:
    """LeRobot features as ``{key: {"type": "VISUAL", "shape": [3, 512, 512]}}``."""
    return {
        key: {"type": kind, "shape": list(shape)} for key, (kind, shape) in feature_summary(features).items()
    }


@register_runner("lerobot", LeRobotRunner)
class LeRobotConfig(RunnerConfig):
    """Configuration of the ``lerobot`` runner.

    - ``policy_path``: a LeRobot pretrained policy directory (``config.json``, ``model.safetensors``,
      ``policy_{pre,post}processor.json`` + their ``.safetensors``), as ``lerobot-train`` saves it.
    - ``device``: ``auto`` = ``cuda``, then ``mps``, then ``cpu``.
    - ``vlm_dtype``: ``bfloat16`` casts SmolVLA's VLM backbone only (the action expert stays float32); other
      policies ignore it (logged).
    - ``vlm_path``: SmolVLA only: a local directory replacing the checkpoint's ``vlm_model_name`` (its config and
      tokenizer; SmolVLA always loads them, even without VLM weights) for cells without a Hugging Face cache.
    - ``step_period_s``: seconds between a chunk's actions; default 1 / the training dataset's fps when the
      checkpoint says (see :func:`dataset_fps`), else 1/30.
    - ``warmup``: run one inference on zeros in :meth:`LeRobotRunner.load`.
    - ``seed``: base seed of the chunk sequence (None: a random one, logged and in ``info()``).
    - ``resize_images``: resize camera images to the checkpoint's image size (area interpolation, as the
      dataset export does); without it a size mismatch is an error naming both sizes.
    - ``threads``: torch intra-op CPU threads, process-wide (None: torch's default, one per core). On a busy
      small CPU, fewer threads than cores avoids oversubscription (measured: 2 threads on 2 cores with one busy
      made a tiny model 20x slower than 1 thread).
    """

    type: Literal["lerobot"] = "lerobot"
    policy_path: Path
    device: Literal["auto", "cuda", "mps", "cpu"] = "auto"
    vlm_dtype: Literal["float32", "bfloat16"] = "float32"
    vlm_path: Path | None = None
    mapping: FeatureMapping = Field(default_factory=FeatureMapping.reference)
    step_period_s: float | None = Field(default=None, gt=0.0)
    warmup: bool = True
    seed: int | None = Field(default=None, ge=0)
    threads: int | None = Field(default=None, ge=1)
    resize_images: bool = False
