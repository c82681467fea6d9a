"""Parameters: merge params.yaml with profile overlays, validate, and expose typed views.

Every stage command and the Snakefile go through :func:`load_params` (or :func:`validate` on a
dict Snakemake already merged), so a bad edit stops the run before any job starts, with a
message that names the key and what was expected.
"""
from __future__ import annotations

import copy
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

import jsonschema
import yaml

# The paper's symbols (Table I); report tables may name these before the variant exists.
PAPER_VARIANTS = (
    "Si-Ran", "Sp-Ran", "Si-Df-f", "Si-Df-p", "Si-Df-fp", "Sp-Df-f", "Sp-Df-p",
    "Sp-Df-f-end", "Sp-Df-p-end", "Sp-Df-fp-end",
)


# libyaml's safe loader where PyYAML was built with it (its wheels are): the same documents, parsed
# about ten times faster than the pure-Python loader, which took ~0.2 s of every job's start-up.
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_load(text: str) -> Any:
    """``yaml.safe_load`` with :data:`_SafeLoader`."""
    return yaml.load(text, Loader=_SafeLoader)


class ConfigError(ValueError):
    """A parameter file is missing, unreadable or violates the schema."""


@lru_cache(maxsize=1)
def schema() -> dict[str, Any]:
    """The JSON schema of the merged parameters (``workflow/schemas/params.schema.yaml``)."""
    text = resources.files("deepfepe.config").joinpath("params.schema.yaml").read_text()
    return safe_load(text)


def deep_merge(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``overlay`` into a copy of ``base``: mappings merge key by key, anything else replaces.

    This is the same rule Snakemake applies to ``--configfile`` overlays.
    """
    out = copy.deepcopy(dict(base))
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read one YAML mapping with the safe loader, with errors that name the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameter file not found: {path}")
    try:
        data = safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of parameters at the top level, got {type(data).__name__}")
    return data


def _key_path(error: jsonschema.ValidationError) -> str:
    parts = [str(p) for p in error.absolute_path]
    return ".".join(parts) if parts else "<top level>"


def _describe(error: jsonschema.ValidationError) -> str:
    """One line naming the key, what was found and what the schema expects."""
    key = _key_path(error)
    found = error.instance
    if error.validator == "additionalProperties":
        extra = sorted(set(found) - set(error.schema.get("properties", {}))) if isinstance(found, dict) else []
        allowed = ", ".join(sorted(error.schema.get("properties", {})))
        # Name each unknown key by its full dotted path (e.g. domains.d.render.motion.speed_mena).
        prefix = "" if key == "<top level>" else f"{key}."
        full = ", ".join(f"{prefix}{k}" for k in extra) or key
        return f"{full}: unknown key(s) {', '.join(map(repr, extra))} in {key}; allowed keys: {allowed}"
    if error.validator == "type":
        hint = ""
        if isinstance(found, str) and error.validator_value in ("number", "integer"):
            hint = " (write floats like 1.0e-4: YAML reads 1e-4 as a string)"
        return f"{key}: expected {error.validator_value}, got {type(found).__name__} {found!r}{hint}"
    if error.validator == "enum":
        return f"{key}: {found!r} is not one of {error.validator_value}"
    if error.validator == "required":
        return f"{key}: {error.message}"
    if error.validator == "propertyNames":
        return f"{key}: invalid name: {error.message}"
    return f"{key}: {error.message}"


def _check_semantics(p: Mapping[str, Any]) -> list[str]:
    """Cross-field rules the schema cannot express; returns problems as 'key: message' lines."""
    problems: list[str] = []
    for name, dom in p["domains"].items():
        if dom["source"] == "disk" and "root" not in dom:
            problems.append(f"domains.{name}.root: required when source is 'disk' (the folder holding sequences/ and poses/)")
        if dom["source"] == "render" and "root" in dom:
            problems.append(f"domains.{name}.root: only for source 'disk'; rendered data always goes to data/<profile>/scenes/{name}")
        if dom["source"] == "render":
            if "render" not in dom:
                problems.append(f"domains.{name}.render: required when source is 'render'")
                continue
            r = dom["render"]
            h, w = r["image_size"]
            if h % 8 or w % 8:
                problems.append(f"domains.{name}.render.image_size: {h}x{w} must be divisible by 8 (SuperPoint cells)")
            for split, seqs in dom["splits"].items():
                if seqs and r["frames"][split] < 2:
                    problems.append(f"domains.{name}.render.frames.{split}: needs at least 2 frames for pairs")
            if dom.get("stereo", {}).get("splits") and "stereo_baseline_m" not in r:
                problems.append(f"domains.{name}.render.stereo_baseline_m: required when domains.{name}.stereo.splits is not "
                                "empty (the rendered right camera's distance from the left one, in metres)")
            for group in ("motion", "scene", "appearance"):
                for key, val in r[group].items():
                    if isinstance(val, list) and len(val) == 2 and all(isinstance(v, (int, float)) for v in val) and val[0] > val[1]:
                        problems.append(f"domains.{name}.render.{group}.{key}: range {val} must be [low, high] with low <= high")
        st = dom.get("stereo")
        for feat, step in (st["cache_frame_step"].items() if st is not None else ()):
            if step % st["frame_step"]:
                problems.append(f"domains.{name}.stereo.cache_frame_step.{feat}: {step} must be 0 or a multiple of "
                                f"frame_step {st['frame_step']} (only every frame_step-th frame has a right image)")
        seen: dict[str, str] = {}
        for split, seqs in dom["splits"].items():
            for s in seqs:
                if s in seen:
                    problems.append(f"domains.{name}.splits.{split}: sequence {s!r} is also in split {seen[s]!r}")
                seen[s] = split
        for s in dom.get("trajectory_files", {}):
            if s not in seen:
                problems.append(f"domains.{name}.trajectory_files.{s}: no split lists sequence {s!r}")
    ev = p["evaluation"]
    for key in ("thresholds_deg", "epipolar_thresholds_px"):
        vals = ev[key]
        if list(vals) != sorted(vals):
            problems.append(f"evaluation.{key}: thresholds must be in increasing order, got {vals}")
    for key in ("rotation_threshold_deg", "translation_threshold_deg"):
        if ev[key] not in ev["thresholds_deg"]:
            problems.append(f"evaluation.{key}: {ev[key]} must be one of evaluation.thresholds_deg {ev['thresholds_deg']}")
    if list(ev["vo"]["lengths_m"]) != sorted(ev["vo"]["lengths_m"]):
        problems.append(f"evaluation.vo.lengths_m: must be increasing, got {ev['vo']['lengths_m']}")
    for d in ev["domains"]:
        if d not in p["domains"]:
            problems.append(f"evaluation.domains: unknown domain {d!r}; defined: {sorted(p['domains'])}")
        elif not p["domains"][d]["splits"]["test"]:
            problems.append(f"evaluation.domains: domain {d!r} has no test sequences")
    if ev["vo"]["domain"] not in ev["domains"]:
        problems.append(f"evaluation.vo.domain: {ev['vo']['domain']!r} must be one of evaluation.domains {ev['domains']}")
    ad = p["fe"]["adaptation"]
    if ad["domain"] not in p["domains"]:
        problems.append(f"fe.adaptation.domain: unknown domain {ad['domain']!r}; defined: {sorted(p['domains'])}")
    elif not p["domains"][ad["domain"]]["splits"]["train"]:
        problems.append(f"fe.adaptation.domain: domain {ad['domain']!r} has no train sequences to pseudo-label")
    for key in ("source_domain", "target_domain"):
        if p["report"][key] not in ev["domains"]:
            problems.append(f"report.{key}: {p['report'][key]!r} must be one of evaluation.domains {ev['domains']}")
    variants = p["variants"]
    for name, v in variants.items():
        if v["init"] != "none" and v["init"] not in variants:
            problems.append(f"variants.{name}.init: names variant {v['init']!r}, which is not defined")
        if v["pose"] in ("ransac", "magsac") and (v["loss"] != "none" or v["end_to_end"] or v["init"] != "none"):
            problems.append(f"variants.{name}: a {v['pose']} variant trains nothing: loss and init must be 'none' and end_to_end false")
        if float(v.get("f_loss_weight", 0.0)) > 0 and v["loss"] != "pose":
            problems.append(f"variants.{name}.f_loss_weight: adds the F-loss to a pose-loss; variant {name} trains with loss {v['loss']!r}")
        if "adapt_steps_fraction" in v and not v["end_to_end"]:
            problems.append(f"variants.{name}.adapt_steps_fraction: scales the DeepF adaptation of an end-to-end run (e2e.adapt); "
                            f"variant {name} is not end-to-end")
        if v["pose"] == "deepf":
            if v["loss"] == "none":
                problems.append(f"variants.{name}.loss: a deepf variant is trained: loss must be 'f' or 'pose'")
            src = variants.get(v["init"]) if v["init"] != "none" else None
            if src is not None and (src["pose"] != "deepf" or src["features"] != v["features"]):
                problems.append(f"variants.{name}.init: {v['init']!r} must be a deepf variant on the same features ({v['features']})")
            if v["end_to_end"]:
                if v["features"] != "superpoint":
                    problems.append(f"variants.{name}.features: end-to-end training fine-tunes SuperPoint: features must be 'superpoint'")
                if v["init"] == "none":
                    problems.append(f"variants.{name}.init: an end-to-end variant starts from a trained Sp-Df variant; name it")
                elif src is not None and src["end_to_end"]:
                    problems.append(f"variants.{name}.init: {v['init']!r} is end-to-end itself; start from a variant trained on the frozen-SuperPoint cache")
            if v["init"] == name:
                problems.append(f"variants.{name}.init: a variant cannot start from its own checkpoint")
    pe = p["pe"]
    if any(v["pose"] == "deepf" for v in variants.values()):
        if pe["domain"] not in p["domains"]:
            problems.append(f"pe.domain: unknown domain {pe['domain']!r}; defined: {sorted(p['domains'])}")
        else:
            for split in ("train", "val"):
                if not p["domains"][pe["domain"]]["splits"][split]:
                    problems.append(f"pe.domain: domain {pe['domain']!r} has no {split} sequences to train DeepF on")
    steps = [s["from_step"] for s in pe["pose_loss"]["schedule"]]
    if steps != sorted(set(steps)):
        problems.append(f"pe.pose_loss.schedule: from_step values must be strictly increasing, got {steps}")
    known = set(PAPER_VARIANTS) | set(variants)
    for table, names in p["report"]["tables"].items():
        for n in names:
            if n not in known:
                problems.append(f"report.tables.{table}: unknown variant {n!r}; defined: {sorted(variants)}")
    return problems


def validate(params: Mapping[str, Any], source: str = "parameters") -> dict[str, Any]:
    """Validate merged parameters; raise :class:`ConfigError` listing every problem found.

    Args:
        params: the merged mapping (params.yaml plus overlays).
        source: names the files in the message.
    Returns:
        The same parameters as a plain dict.
    """
    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(params), key=lambda e: list(map(str, e.absolute_path)))
    problems = [_describe(e) for e in errors]
    if not problems:
        problems = _check_semantics(params)
    if problems:
        lines = "\n  ".join(problems)
        raise ConfigError(f"invalid {source}:\n  {lines}")
    return dict(params)


def load_params(configfiles: Iterable[str | Path] = ("params.yaml",)) -> dict[str, Any]:
    """Read, merge (in order) and validate parameter files; the first is usually params.yaml.

    A single path (str or Path) is one file, not an iterable of characters.
    """
    files = [configfiles] if isinstance(configfiles, (str, Path)) else list(configfiles)
    if not files:
        raise ConfigError("no parameter file given")
    merged: dict[str, Any] = {}
    for f in files:
        merged = deep_merge(merged, read_yaml(f))
    return validate(merged, source=" + ".join(map(str, files)))


def variant_names(params: Mapping[str, Any]) -> list[str]:
    """Variant names in params.yaml order."""
    return list(params["variants"])


def sequences(params: Mapping[str, Any], domain: str, split: str) -> list[str]:
    """Sequence ids of one split of one domain."""
    try:
        return list(params["domains"][domain]["splits"][split])
    except KeyError:
        raise ConfigError(f"unknown domain/split {domain!r}/{split!r}; domains: {sorted(params['domains'])}") from None
