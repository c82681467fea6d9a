"""Parameter loading and validation: every shipped profile validates, and every bad edit of the
merged parameters stops with a ConfigError whose message names the offending key path."""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Callable

import pytest

from deepfepe.config import ConfigError, deep_merge, load_params, sequences, validate

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "params.yaml"
PROFILES = REPO / "workflow" / "params"


# --- shipped profiles ---------------------------------------------------------------------
def test_default_params_validate():
    p = load_params([PARAMS])
    assert p["profile"] == "default"
    assert list(p["variants"])[:3] == ["Si-Ran", "Si-MAGSAC", "Sp-Ran"]
    assert p["domains"]["synth-kitti"]["render"]["frames"]["test"] == 640
    assert p["estimators"]["ransac"]["threshold_px"] == pytest.approx(0.1)
    # Floats written as 1.0e-5 are floats, not strings.
    assert isinstance(p["features"]["sift"]["contrast_threshold"], float)


def test_ci_overlay_validates_and_overrides_only_what_it_names():
    base = load_params([PARAMS])
    p = load_params([PARAMS, PROFILES / "ci.yaml"])
    assert p["profile"] == "ci"
    k = p["domains"]["synth-kitti"]
    assert k["splits"]["train"] == ["00", "01"]          # a list replaces the default's four
    assert k["render"]["frames"] == {"train": 20, "val": 10, "test": 70}
    # Siblings of overridden keys come from params.yaml.
    assert k["render"]["image_size"] == base["domains"]["synth-kitti"]["render"]["image_size"]
    assert k["render"]["motion"] == base["domains"]["synth-kitti"]["render"]["motion"]
    assert p["evaluation"]["vo"] == {"domain": "synth-kitti", "lengths_m": [10.0, 20.0, 30.0], "step_frames": 5, "align": True}
    assert p["domains"]["synth-apollo"]["render"]["frames"]["test"] == 30
    assert p["variants"] == base["variants"]


def test_paper_overlay_validates():
    p = load_params([PARAMS, PROFILES / "paper.yaml"])
    assert p["profile"] == "paper"
    assert p["domains"]["synth-kitti"]["render"]["image_size"] == [376, 1240]
    assert p["domains"]["synth-kitti"]["splits"]["val"] == ["08"]
    assert p["evaluation"]["vo"]["lengths_m"][-1] == 800.0
    assert p["domains"]["synth-apollo"]["render"]["intrinsics"] == [512.1, 510.5, 374.7, 300.0]
    # Untouched render keys survive the merge.
    assert p["domains"]["synth-kitti"]["render"]["camera_height"] == 1.65


def test_paper_plus_real_kitti_validates():
    p = load_params([PARAMS, PROFILES / "paper.yaml", PROFILES / "real-kitti.yaml"])
    assert p["profile"] == "paper"
    assert set(p["domains"]) == {"synth-kitti", "synth-apollo", "kitti", "apollo"}
    assert p["domains"]["kitti"]["source"] == "disk"
    assert p["domains"]["kitti"]["root"] == "/data/kitti/odometry/dataset"
    assert p["evaluation"]["domains"] == ["kitti", "apollo"]
    assert p["evaluation"]["vo"]["domain"] == "kitti"
    assert p["evaluation"]["vo"]["lengths_m"][-1] == 800.0      # from paper.yaml, kept
    assert (p["report"]["source_domain"], p["report"]["target_domain"]) == ("kitti", "apollo")
    assert sequences(p, "kitti", "test") == ["09", "10"]


# --- bad edits ----------------------------------------------------------------------------
def _set(path: str, value: Any) -> Callable[[dict], None]:
    """A mutation that sets the dotted key ``path`` (keys may contain '-')."""
    *parents, last = path.split(".")

    def f(p: dict) -> None:
        node = p
        for k in parents:
            node = node[k]
        node[last] = value

    return f


def _rename_speed_mean(p: dict) -> None:
    m = p["domains"]["synth-kitti"]["render"]["motion"]
    m["speed_mena"] = m.pop("speed_mean")


def _misspell_variant(p: dict) -> None:
    names = p["report"]["tables"]["sift"]
    names[names.index("Si-Ran")] = "Si-Rann"


def _add_variant_with_missing_init(p: dict) -> None:
    p["variants"]["Si-Ran2"] = {"features": "sift", "pose": "ransac", "loss": "none", "init": "Si-Nope", "end_to_end": False}


def _disk_without_root(p: dict) -> None:
    d = p["domains"]["synth-apollo"]
    d["source"] = "disk"
    d.pop("render")


def _swap_thresholds(p: dict) -> None:
    th = p["evaluation"]["thresholds_deg"]
    th[0], th[1] = th[1], th[0]


# (id, mutation, dotted key path the message must name, further substrings it must contain)
BAD_EDITS: list[tuple[str, Callable[[dict], None], str, tuple[str, ...]]] = [
    ("unknown-top-level-key", _set("sedes", [0]), "sedes", ("unknown key",)),
    ("unknown-nested-key", _rename_speed_mean, "domains.synth-kitti.render.motion.speed_mena", ("unknown key", "speed_mean")),
    ("misspelt-variant-in-tables", _misspell_variant, "report.tables.sift", ("'Si-Rann'", "unknown variant")),
    ("features-surf", _set("variants.Si-Ran.features", "surf"), "variants.Si-Ran.features", ("'surf'", "sift")),
    ("float-as-string", _set("estimators.ransac.threshold_px", "1e-4"), "estimators.ransac.threshold_px", ("1.0e-4", "str")),
    ("negative-threshold", _set("estimators.ransac.threshold_px", -0.1), "estimators.ransac.threshold_px", ("-0.1",)),
    ("confidence-above-1", _set("estimators.magsac.confidence", 1.5), "estimators.magsac.confidence", ("1.5",)),
    ("threshold-for-unknown-features", _set("estimators.ransac.feature_threshold_px", {"orb": 0.3}), "estimators.ransac.feature_threshold_px.orb", ("unknown key", "superpoint")),
    ("publish-unknown", _set("pe.train.publish", "latest"), "pe.train.publish", ("latest",)),
    ("steps-fraction-zero", _set("variants.Si-Df-fp.steps_fraction", 0.0), "variants.Si-Df-fp.steps_fraction", ("0.0",)),
    ("steps-fraction-string", _set("variants.Si-Df-fp.steps_fraction", "0.5"), "variants.Si-Df-fp.steps_fraction", ("'0.5'",)),
    ("adapt-steps-fraction-zero", _set("variants.Sp-Df-f-end.adapt_steps_fraction", 0.0), "variants.Sp-Df-f-end.adapt_steps_fraction", ("0.0",)),
    ("adapt-steps-fraction-string", _set("variants.Sp-Df-f-end.adapt_steps_fraction", "2"), "variants.Sp-Df-f-end.adapt_steps_fraction", ("'2'",)),
    ("feature-threshold-zero", _set("estimators.ransac.feature_threshold_px", {"superpoint": 0.0}), "estimators.ransac.feature_threshold_px.superpoint", ("0.0",)),
    ("image-size-not-div-8", _set("domains.synth-kitti.render.image_size", [130, 416]), "domains.synth-kitti.render.image_size", ("130x416", "divisible by 8")),
    ("init-names-missing-variant", _add_variant_with_missing_init, "variants.Si-Ran2.init", ("'Si-Nope'",)),
    ("thresholds-out-of-order", _swap_thresholds, "evaluation.thresholds_deg", ("increasing",)),
    ("rotation-threshold-not-listed", _set("evaluation.rotation_threshold_deg", 0.3), "evaluation.rotation_threshold_deg", ("0.3",)),
    ("vo-lengths-decreasing", _set("evaluation.vo.lengths_m", [400.0, 300.0, 200.0]), "evaluation.vo.lengths_m", ("increasing",)),
    ("evaluation-unknown-domain", _set("evaluation.domains", ["synth-kitti", "synth-apollo", "synth-moon"]), "evaluation.domains", ("'synth-moon'",)),
    ("sequence-in-two-splits", _set("domains.synth-kitti.splits.test", ["09", "04"]), "domains.synth-kitti.splits.test", ("'04'", "'val'")),
    ("disk-domain-without-root", _disk_without_root, "domains.synth-apollo.root", ("disk",)),
    ("render-domain-with-root", _set("domains.synth-kitti.root", "/data/kitti"), "domains.synth-kitti.root", ("render",)),
    ("range-reversed", _set("domains.synth-kitti.render.scene.setback", [10.0, 6.0]), "domains.synth-kitti.render.scene.setback", ("low <= high",)),
    ("seeds-empty", _set("seeds", []), "seeds", ("non-empty",)),
    ("threads-zero", _set("threads", 0), "threads", ("minimum",)),
    ("source-domain-not-evaluated", _set("report.source_domain", "kitti"), "report.source_domain", ("'kitti'", "evaluation.domains")),
    ("adaptation-domain-unknown", _set("fe.adaptation.domain", "kitti"), "fe.adaptation.domain", ("'kitti'", "unknown domain")),
    ("vo-domain-not-evaluated", _set("evaluation.vo.domain", "synth-moon"), "evaluation.vo.domain", ("'synth-moon'",)),
    ("too-few-frames", _set("domains.synth-apollo.render.frames.test", 1), "domains.synth-apollo.render.frames.test", ("at least 2",)),
    ("bad-variant-name", lambda p: p["variants"].update({"Xx-Ran": dict(p["variants"]["Si-Ran"])}), "variants", ("Xx-Ran",)),
    ("ransac-with-end-to-end", _set("variants.Si-MAGSAC.end_to_end", True), "variants.Si-MAGSAC", ("trains nothing",)),
    ("end-to-end-on-sift", _set("variants.Si-Df-fp.end_to_end", True), "variants.Si-Df-fp.features", ("fine-tunes SuperPoint",)),
    ("end-to-end-without-init", _set("variants.Sp-Df-p-end.init", "none"), "variants.Sp-Df-p-end.init", ("starts from a trained Sp-Df",)),
    ("end-to-end-from-end-to-end", _set("variants.Sp-Df-fp-end.init", "Sp-Df-f-end"), "variants.Sp-Df-fp-end.init",
     ("'Sp-Df-f-end' is end-to-end",)),
    ("e2e-lr-string", _set("e2e.train.lr", "1e-4"), "e2e.train.lr", ("str",)),
    ("negative-learning-rate", _set("pe.train.lr", -1.0e-4), "pe.train.lr", ("-0.0001",)),
    ("zero-magicpoint-lr", _set("fe.magicpoint.lr", 0.0), "fe.magicpoint.lr", ("0.0",)),
    ("fe-width-string", _set("fe.width", "0.5"), "fe.width", ("str",)),
    ("e2e-unknown-key", _set("e2e.train.epochs", 3), "e2e.train.epochs", ("unknown key",)),
]


def test_default_params_are_a_valid_base_for_the_bad_edits(default_params):
    # Without this, the table below would pass for a validator that rejects everything.
    assert validate(copy.deepcopy(default_params)) == default_params


@pytest.mark.parametrize("mutate, key, also", [pytest.param(m, k, a, id=i) for i, m, k, a in BAD_EDITS])
def test_bad_edit_names_the_key(default_params, mutate, key, also):
    p = copy.deepcopy(default_params)
    mutate(p)
    with pytest.raises(ConfigError) as info:
        validate(p, source="test params")
    msg = str(info.value)
    assert msg.startswith("invalid test params:")
    # The offending key opens one of the problem lines.
    lines = [line.strip() for line in msg.splitlines()[1:]]
    assert any(line.startswith(key + ":") or line.startswith(key + ",") for line in lines), msg
    for s in also:
        assert s in msg, msg


def test_every_problem_is_listed_not_only_the_first(default_params):
    p = copy.deepcopy(default_params)
    p["threads"] = 0
    p["estimators"]["ransac"]["confidence"] = 1.5
    with pytest.raises(ConfigError) as info:
        validate(p)
    msg = str(info.value)
    assert "threads:" in msg and "estimators.ransac.confidence:" in msg


def test_validation_does_not_modify_its_input(default_params):
    p = copy.deepcopy(default_params)
    validate(p)
    assert p == default_params


# --- files --------------------------------------------------------------------------------
def test_missing_file_names_the_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_params([PARAMS, missing])


def test_yaml_list_names_the_file(tmp_path):
    f = tmp_path / "list.yaml"
    f.write_text("- a\n- b\n")
    with pytest.raises(ConfigError) as info:
        load_params([PARAMS, f])
    assert str(f) in str(info.value)
    assert "mapping" in str(info.value) and "list" in str(info.value)


def test_invalid_yaml_names_the_file(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("threads: [1, 2\n")
    with pytest.raises(ConfigError) as info:
        load_params([PARAMS, f])
    assert str(f) in str(info.value) and "not valid YAML" in str(info.value)


def test_no_files_is_an_error():
    with pytest.raises(ConfigError):
        load_params([])


def test_empty_overlay_changes_nothing(tmp_path):
    f = tmp_path / "empty.yaml"
    f.write_text("# nothing\n")
    assert load_params([PARAMS, f]) == load_params([PARAMS])


def test_overlay_file_overrides_one_nested_value(tmp_path):
    f = tmp_path / "overlay.yaml"
    f.write_text("estimators:\n  ransac:\n    threshold_px: 0.5\n")
    base = load_params([PARAMS])
    p = load_params([PARAMS, f])
    assert p["estimators"]["ransac"]["threshold_px"] == 0.5
    assert base["estimators"]["ransac"]["threshold_px"] == pytest.approx(0.1)
    # Siblings at every level are kept.
    assert p["estimators"]["ransac"]["confidence"] == base["estimators"]["ransac"]["confidence"] == 0.99
    assert p["estimators"]["ransac"]["max_iters"] == base["estimators"]["ransac"]["max_iters"] == 5000
    assert p["estimators"]["magsac"] == base["estimators"]["magsac"]
    assert {k: v for k, v in p.items() if k != "estimators"} == {k: v for k, v in base.items() if k != "estimators"}


def test_overlay_files_merge_in_order(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("threads: 3\nprofile: a\n")
    b.write_text("threads: 5\n")
    p = load_params([PARAMS, a, b])
    assert p["threads"] == 5 and p["profile"] == "a"
    assert load_params([PARAMS, b, a])["threads"] == 3


def test_bad_overlay_file_error_names_the_files(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("estimators:\n  ransac:\n    threshold_px: 1e-4\n")   # YAML 1.1: a string
    with pytest.raises(ConfigError) as info:
        load_params([PARAMS, f])
    msg = str(info.value)
    assert str(f) in msg and "params.yaml" in msg
    assert "estimators.ransac.threshold_px" in msg and "1.0e-4" in msg


# --- deep_merge ---------------------------------------------------------------------------
def test_deep_merge_mappings_merge_lists_replace():
    base = {"a": {"x": 1, "y": [1, 2, 3], "z": {"p": 1, "q": 2}}, "b": [1, 2], "c": "keep"}
    overlay = {"a": {"y": [9], "z": {"q": 20}, "new": True}, "b": [7]}
    out = deep_merge(base, overlay)
    assert out == {"a": {"x": 1, "y": [9], "z": {"p": 1, "q": 20}, "new": True}, "b": [7], "c": "keep"}
    # Inputs are not modified and the result shares no mutable parts with them.
    assert base == {"a": {"x": 1, "y": [1, 2, 3], "z": {"p": 1, "q": 2}}, "b": [1, 2], "c": "keep"}
    assert overlay == {"a": {"y": [9], "z": {"q": 20}, "new": True}, "b": [7]}
    out["a"]["y"].append(10)
    out["a"]["z"]["p"] = 100
    assert overlay["a"]["y"] == [9] and base["a"]["z"]["p"] == 1


def test_deep_merge_scalar_and_mapping_replace_each_other():
    assert deep_merge({"a": {"x": 1}}, {"a": 5}) == {"a": 5}
    assert deep_merge({"a": 5}, {"a": {"x": 1}}) == {"a": {"x": 1}}
    assert deep_merge({"a": {"x": 1}}, {"a": {}}) == {"a": {"x": 1}}
    assert deep_merge({"a": [1]}, {"a": []}) == {"a": []}


def test_sequences_unknown_domain_is_a_config_error(default_params):
    assert sequences(default_params, "synth-kitti", "val") == ["04"]
    with pytest.raises(ConfigError, match="synth-moon"):
        sequences(default_params, "synth-moon", "test")


def test_a_single_path_is_one_file_not_its_characters():
    as_str = load_params(str(PARAMS))
    assert as_str == load_params(PARAMS) == load_params([PARAMS])


# --- snakemake --config ---------------------------------------------------------------------
def test_snakemake_refuses_config_key_value_and_takes_the_same_value_from_an_overlay(tmp_path):
    """`snakemake --config key=value` stops before any job with a message that names the problem
    (the stage commands read only params.yaml and the --configfile overlays, so they would not see
    the value); the same value in an overlay file passed with --configfile is accepted."""
    import subprocess
    import sys

    from tests.pipeline import copy_project, env

    work = copy_project(tmp_path / "work")
    (work / "other.yaml").write_text("profile: other\n")

    def dry_run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "snakemake", "-n", "-c1", "--configfile", "workflow/params/ci.yaml", *args],
                              cwd=work, env=env(), capture_output=True, text=True, timeout=120)

    r = dry_run("--config", "profile=other")
    out = r.stdout + r.stderr
    assert r.returncode != 0, out[-3000:]
    assert "deepfepe: parameters given with --config key=value are not seen by the stage commands" in out, out[-3000:]
    assert "--configfile" in out.split("--config key=value", 1)[1]  # and says what to do instead
    assert "This was a dry-run" not in out and not (work / "data").exists() and not (work / "reports").exists()
    ok = dry_run("other.yaml")  # --configfile workflow/params/ci.yaml other.yaml
    assert ok.returncode == 0 and "This was a dry-run" in ok.stdout + ok.stderr, (ok.stdout + ok.stderr)[-3000:]
    assert "data/other/" in ok.stdout + ok.stderr  # the overlay's profile names the data folder


def test_the_fast_yaml_loader_reads_every_parameter_file_as_the_safe_loader_does():
    """config.safe_load (libyaml where available) against PyYAML's pure-Python safe loader."""
    import yaml

    from deepfepe import config

    files = [REPO / "params.yaml", *sorted((REPO / "workflow/params").glob("*.yaml")),
             REPO / "deepfepe/config/params.schema.yaml"]
    for f in files:
        text = f.read_text()
        assert repr(config.safe_load(text)) == repr(yaml.safe_load(text)), f
    # PyYAML's YAML 1.1 resolver: 1e-4 (no dot) stays a string, which the schema then rejects.
    assert config.safe_load("a: 1e-4\nb: 1.0e-4\nc: on\n") == {"a": "1e-4", "b": 1.0e-4, "c": True}
