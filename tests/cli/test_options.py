"""Options generated from a config dataclass (rosa.cli.options): one option per field, named, documented and
bounded as the field is; older spellings accepted but not listed; every command's options follow its config."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

import pytest
import typer
from typer.main import get_command
from typer.testing import CliRunner

from rosa.cli import app
from rosa.cli.collect import DEMO_FIELDS_NOT_IN_CLI, STATE_FIELDS_NOT_IN_CLI
from rosa.cli.lerobot import EXPORT_FIELDS_NOT_IN_CLI, MAPPING_FIELDS_NOT_IN_CLI
from rosa.cli.options import Fields, Flag, config_options, field_docs, flag_name
from rosa.data.episodes import DemoCollectionConfig
from rosa.data.lerobot import ExportConfig, KinematicsMapping, LeRobotMapping
from rosa.data.states import StateCollectionConfig
from rosa.evaluate import EvalConfig
from rosa.experiments.confirmatory import ConfirmatoryConfig
from rosa.experiments.demo import DemoConfig
from rosa.experiments.mechanism import MechanismConfig
from rosa.experiments.metaworld import MetaWorldStudyConfig
from rosa.pretrain import PretrainConfig
from rosa.robots import RobotStatesConfig
from rosa.train.config import TrainConfig

runner = CliRunner()


@dataclass(frozen=True)
class _Toy:
    name: str
    """The toy's name."""
    count: int = field(default=3, metadata={"range": (1, 10)})
    """How many."""
    scale: float | None = field(default=None, metadata={"range": (0.0, 2.0)})
    """A scale."""
    loud: bool = True
    """Say it loudly."""
    tags: tuple[str, ...] = ()
    """Tags."""
    margin: tuple[float, float] = (0.5, 1.0)
    """Two margins."""
    slots: tuple[int, ...] = (0, 1)
    """Indices."""
    out: str = field(default="toys", metadata={"path": True})
    """Where to write."""
    inputs: tuple[str, ...] = field(default=(), metadata={"path": True})
    """Input dirs."""

    def __post_init__(self) -> None:
        if self.name == "bad":
            raise ValueError("_Toy.name: expected anything but 'bad'")


def _toy_app(**flags: Flag) -> tuple[typer.Typer, list[tuple[_Toy, frozenset[str]]]]:
    seen: list[tuple[_Toy, frozenset[str]]] = []
    toy = typer.Typer(rich_markup_mode=None)  # the plain layout, as rosa's

    @toy.command()
    @config_options(_Toy, flags=flags)
    def make(fields: Fields, extra: int = typer.Option(0, help="Not a field.")) -> None:
        """Make a toy."""
        try:
            seen.append((_Toy(**fields.values), fields.given))
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None

    @toy.command()
    def other() -> None:  # a second command, so that `make` is a subcommand
        """Nothing."""

    return toy, seen


def test_each_field_is_an_option_named_and_documented_as_the_field() -> None:
    toy, _ = _toy_app()
    text = runner.invoke(toy, ["make", "--help"]).output
    for f in dataclasses.fields(_Toy):
        assert flag_name(f.name) in text, f.name
        assert field_docs(_Toy)[f.name] in " ".join(text.split()), f.name
    assert "--loud / --no-loud" in text and "--extra" in text and "1<=x<=10" in text


def test_the_values_build_the_config_with_its_defaults_and_the_given_names() -> None:
    toy, seen = _toy_app(tags=Flag(split=True))
    r = runner.invoke(toy, ["make", "--name", "a", "--tags", "x,y", "--tags", "z", "--margin", "0,2"])
    assert r.exit_code == 0, r.output
    cfg, given = seen.pop()
    assert cfg == _Toy(name="a", tags=("x", "y", "z"), margin=(0.0, 2.0))
    assert given == {"name", "tags", "margin"}


def test_a_one_value_list_option_keeps_the_last_value_given() -> None:
    toy, seen = _toy_app(tags=Flag(split=True, repeat=False))
    r = runner.invoke(toy, ["make", "--name", "a", "--tags", "x,y", "--tags", "z, w"])
    assert r.exit_code == 0, r.output
    assert seen.pop()[0].tags == ("z", "w")


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--count", "0"], "--count"),
        (["--scale", "nan"], "--scale"),
        (["--scale", "3"], "--scale"),
        (["--margin", "1"], "--margin"),
        (["--margin", "-1,2"], "--margin"),
        (["--slots", "1,x"], "--slots"),
    ],
)
def test_bad_values_exit_2_naming_the_flag(args: list[str], flag: str) -> None:
    toy, seen = _toy_app()
    r = runner.invoke(toy, ["make", "--name", "a", *args])
    assert r.exit_code == 2 and flag in r.output and not seen, r.output


def test_an_index_list_is_one_comma_separated_option() -> None:
    toy, seen = _toy_app()
    assert "[default: 0,1]" in runner.invoke(toy, ["make", "--help"]).output
    r = runner.invoke(toy, ["make", "--name", "a"])
    assert r.exit_code == 0 and seen.pop()[0].slots == (0, 1)
    r = runner.invoke(toy, ["make", "--name", "a", "--slots", "3,4,5"])
    assert r.exit_code == 0 and seen.pop()[0].slots == (3, 4, 5)


def test_an_option_in_a_form_of_its_own_is_parsed_by_its_flag() -> None:
    def parse(text: str) -> tuple[float, ...]:
        if text == "wide":
            return (2.0, 2.0)
        try:
            return tuple(float(v) for v in text.split("/"))
        except ValueError:
            raise typer.BadParameter(f"--margin: expected wide or a/b, got {text!r}") from None

    toy, seen = _toy_app(margin=Flag(parse=parse))
    for args, margin in [
        ([], (0.5, 1.0)),
        (["--margin", "wide"], (2.0, 2.0)),
        (["--margin", "-1/3"], (-1.0, 3.0)),
    ]:
        r = runner.invoke(toy, ["make", "--name", "a", *args])
        assert r.exit_code == 0, r.output
        assert seen.pop()[0].margin == margin
    r = runner.invoke(toy, ["make", "--name", "a", "--margin", "1,2"])
    assert r.exit_code == 2 and "expected wide or a/b" in r.output and not seen


def test_the_configs_own_checks_still_run() -> None:
    toy, seen = _toy_app()
    r = runner.invoke(toy, ["make", "--name", "bad"])
    assert r.exit_code == 2 and "_Toy.name" in r.output and not seen


def test_an_older_spelling_is_accepted_and_not_listed() -> None:
    toy, seen = _toy_app(count=Flag(aliases={"--n": None}), loud=Flag(aliases={"--quiet": False}))
    text = runner.invoke(toy, ["make", "--help"]).output
    assert "--n " not in text and "--quiet" not in text
    r = runner.invoke(toy, ["make", "--name", "a", "--n", "7", "--quiet"])
    assert r.exit_code == 0, r.output
    cfg, given = seen.pop()
    assert (cfg.count, cfg.loud) == (7, False) and {"count", "loud"} <= given
    r = runner.invoke(toy, ["make", "--name", "a", "--n", "70"])
    assert r.exit_code == 2 and "--n" in r.output  # checked as its option is


def _metavar(text: str, flag: str) -> str:
    """The metavar ``--help`` shows after ``flag``."""
    m = re.search(rf"^\s+{re.escape(flag)} (<[^>]+>)", text, re.M)
    assert m, text
    return m.group(1)


def test_a_path_field_shows_a_path_metavar_and_takes_a_string() -> None:
    toy, seen = _toy_app()
    text = runner.invoke(toy, ["make", "--help"]).output
    assert _metavar(text, "--out") == "<path>" and _metavar(text, "--inputs") == "<list[Path]>"
    assert _metavar(text, "--name") == "<str>" and _metavar(text, "--tags") == "<list[str]>"
    r = runner.invoke(toy, ["make", "--name", "a", "--out", "d/", "--inputs", "x", "--inputs", "y"])
    assert r.exit_code == 0, r.output
    cfg, _ = seen.pop()
    assert (cfg.out, cfg.inputs) == ("d/", ("x", "y"))  # as given: a metavar, not a Path conversion
    # A command's Flag says otherwise where it needs to.
    text = runner.invoke(_toy_app(name=Flag(path=True), out=Flag(path=False))[0], ["make", "--help"]).output
    assert _metavar(text, "--name") == "<path>" and _metavar(text, "--out") == "<str>"


def test_a_path_flag_on_a_number_is_refused() -> None:
    with pytest.raises(TypeError, match="_Toy.count: a path field must be a str"):
        config_options(_Toy, flags={"count": Flag(path=True)})


def test_a_flag_for_no_field_is_refused() -> None:
    with pytest.raises(ValueError, match="names no fields"):
        config_options(_Toy, flags={"nope": Flag()})


def _command(*path: str):
    cmd = get_command(app)
    for name in path:
        cmd = cmd.commands[name]  # type: ignore[attr-defined]
    return cmd


def _params(*path: str) -> set[str]:
    return {p.name for p in _command(*path).params if p.name}


def _listed_flags(*path: str) -> set[str]:
    return {o for p in _command(*path).params if not getattr(p, "hidden", False) for o in p.opts}


# The config behind each generated command, and the fields it leaves out on purpose (each with its reason there).
GENERATED = [
    (("train",), TrainConfig, {"extra", "tensorboard"}),
    (("demo",), DemoConfig, set()),
    (("eval",), EvalConfig, set()),
    (("pretrain",), PretrainConfig, set()),
    (("collect", "robot-states"), RobotStatesConfig, set()),
    (("collect", "demos"), DemoCollectionConfig, set(DEMO_FIELDS_NOT_IN_CLI)),
    (("collect", "states"), StateCollectionConfig, set(STATE_FIELDS_NOT_IN_CLI)),
    (("data", "import-lerobot"), LeRobotMapping, set(MAPPING_FIELDS_NOT_IN_CLI)),
    (("data", "import-lerobot"), KinematicsMapping, set()),
    (("data", "export-lerobot"), ExportConfig, set(EXPORT_FIELDS_NOT_IN_CLI)),
    (("experiment", "confirmatory"), ConfirmatoryConfig, set()),
    (("experiment", "mechanism"), MechanismConfig, set()),
    (("experiment", "metaworld"), MetaWorldStudyConfig, {"bounds_seeds"}),
]


@pytest.mark.parametrize(
    ("path", "cls", "left_out"), GENERATED, ids=[f"{' '.join(g[0])} {g[1].__name__}" for g in GENERATED]
)
def test_every_config_field_is_an_option_of_its_command(path, cls, left_out) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    assert names - left_out <= _params(*path)
    assert left_out <= names


@pytest.mark.parametrize(
    ("path", "old", "new"),
    [
        (("train",), "--steps", "--max-steps"),
        (("train",), "--save-every", "--save-every-steps"),
        (("train",), "--fixed-states", "--redraw-states"),
        (("pretrain",), "--steps", "--max-steps"),
        (("sim", "render"), "--size", "--image-size"),
        (("sim", "expert"), "--size", "--image-size"),
    ],
)
def test_older_flag_names_are_hidden_from_help(path, old, new, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "120")
    text = runner.invoke(app, [*path, "--help"]).output
    assert new in text and not re.search(rf"{re.escape(old)}\b(?!-)", text), text


def test_the_older_train_flags_set_their_fields(monkeypatch, tmp_path) -> None:
    import rosa.train

    seen: list[TrainConfig] = []
    monkeypatch.setattr(rosa.train, "train", lambda cfg, overwrite=False: seen.append(cfg) or cfg.out)
    args = ["train", "--data", "d", "--out", str(tmp_path / "r"), "--steps", "5", "--save-every", "7"]
    r = runner.invoke(app, [*args, "--fixed-states"])
    assert r.exit_code == 0, r.output
    assert (seen[-1].max_steps, seen[-1].save_every_steps, seen[-1].redraw_states) == (5, 7, False)
    r = runner.invoke(app, ["train", "--data", "d", "--out", str(tmp_path / "r"), "--no-redraw-states"])
    assert r.exit_code == 0 and seen[-1].redraw_states is False


def test_one_image_size_flag_across_commands() -> None:
    for path in [
        ("sim", "render"),
        ("sim", "expert"),
        ("collect", "demos"),
        ("collect", "states"),
        ("eval",),
    ]:
        assert "--image-size" in _listed_flags(*path) and "--size" not in _listed_flags(*path), path


# Options that take a directory or file show <path> (<list[Path]> when repeated), as they did when hand-written.
PATH_OPTIONS = [
    (("train",), "--data", "<list[Path]>"),
    (("train",), "--out", "<path>"),
    (("train",), "--states", "<list[Path]>"),
    (("train",), "--bounds-from", "<list[Path]>"),
    (("pretrain",), "--out", "<path>"),
    (("demo",), "--out", "<path>"),
    (("eval",), "--out", "<path>"),
    (("collect", "demos"), "--out", "<path>"),
    (("collect", "states"), "--out", "<path>"),
    (("collect", "states"), "--workspace-from", "<path>"),
    (("data", "export-llava"), "--states", "<list[Path]>"),
]


@pytest.mark.parametrize(
    ("path", "flag", "metavar"), PATH_OPTIONS, ids=[f"{' '.join(p)} {f}" for p, f, _ in PATH_OPTIONS]
)
def test_path_options_show_a_path_metavar(path, flag, metavar, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "120")
    text = runner.invoke(app, [*path, "--help"]).output
    assert _metavar(text, flag) == metavar


@pytest.mark.parametrize("name", ["confirmatory", "mechanism"])
def test_a_study_gets_only_the_fields_given_on_its_command_line(name, monkeypatch, tmp_path) -> None:
    # Only what was typed overrides the scale's design: the tiny scale keeps its own defaults.
    import rosa.cli.experiments as cli

    seen: dict = {}

    def fake(experiment, scale, results, workers, progress, **options):
        seen.update(experiment=experiment, scale=scale, **options)
        (tmp_path / "table.md").write_text("| table |")
        return tmp_path

    monkeypatch.setattr(cli, "run_experiment", fake)
    args = [
        "experiment",
        name,
        "--scale",
        "tiny",
        "--seeds",
        "0,3",
        "--arms",
        "baseline,rosa",
        "--eval-episodes",
        "4",
    ]
    r = runner.invoke(app, args + (["--no-require-pilot"] if name == "confirmatory" else []))
    assert r.exit_code == 0, r.output
    given = {k: v for k, v in seen.items() if k in ("seeds", "arms", "eval_episodes", "closed_loop", "steps")}
    assert given == {"seeds": (0, 3), "arms": ("baseline", "rosa"), "eval_episodes": 4}
    assert seen["scale"] == "tiny" and "| table |" in r.output


def test_no_arm_closed_loop_is_spelt_none(monkeypatch, tmp_path) -> None:
    import rosa.cli.experiments as cli

    seen: dict = {}
    monkeypatch.setattr(cli, "run_experiment", lambda *a, **o: (seen.update(o), tmp_path)[1])
    (tmp_path / "table.md").write_text("")
    r = runner.invoke(app, ["experiment", "mechanism", "--scale", "tiny", "--closed-loop", "none"])
    assert r.exit_code == 0, r.output
    assert seen["closed_loop"] == ()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["experiment", "confirmatory", "--steps", "0", "--power"], "--steps"),
        (
            ["experiment", "confirmatory", "--arms", "rosa,rosa-shuffled", "--power"],
            "ConfirmatoryConfig.arms",
        ),
        (["experiment", "confirmatory", "--start", "web", "--power"], "ConfirmatoryConfig.start"),
        (["experiment", "mechanism", "--closed-loop", "rosa-1to1", "--arms", "baseline,rosa"], "closed_loop"),
        (["experiment", "mechanism", "--bin-sigma", "nan"], "--bin-sigma"),
    ],
)
def test_a_study_refuses_a_bad_design_before_running(args, message) -> None:
    r = runner.invoke(app, args)
    assert r.exit_code in (1, 2) and message in r.output, r.output
    assert "Traceback" not in r.output
