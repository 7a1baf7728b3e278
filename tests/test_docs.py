"""Every example in the README and docs/ runs as written; every command in their code blocks names
flags the command takes (the tuner's are parsed and validated by its own parser, without running)."""

import glob
import os
import re
import shlex

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))


def _blocks(path, lang):
    return re.findall(r"```" + lang + r"\n(.*?)```", open(path).read(), re.S)


def _commands():
    """(page, command line) of every `python -m ...` line in a fenced block (continuations joined)."""
    out = []
    for page in PAGES:
        for block in re.findall(r"```[a-z]*\n(.*?)```", open(page).read(), re.S):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split("#")[0].strip()
                for part in re.split(r"&&|\|\|", line):
                    words = shlex.split(part)
                    while words and "python" in words[0] and len(words) > 2 and words[1] == "-m":
                        rest = words[3:]
                        cut = rest.index("--") if "--" in rest else len(rest)
                        out.append((os.path.basename(page), words[2], rest[:cut]))
                        words = rest[cut + 1:]
                    if words[:1] == ["srun"]:
                        k = next((i for i, w in enumerate(words) if "python" in w), None)
                        if k is not None and k + 2 < len(words):
                            out.append((os.path.basename(page), words[k + 2], words[k + 3:]))
    return out


def test_readme_api_example_runs(capsys):
    blocks = _blocks(os.path.join(ROOT, "README.md"), "python")
    assert blocks, "README has no python example"
    assert len(blocks[0].strip().splitlines()) <= 20
    exec(compile(blocks[0], "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(10000, 2)" in out and "(4096, 2)" in out


def test_real_loop_example_runs(capsys):
    blocks = _blocks(os.path.join(ROOT, "docs", "scenarios.md"), "python")
    assert blocks, "docs/scenarios.md has no real-loop example"
    exec(compile(blocks[0], "scenarios.md", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("(64,)") and lines[-2] in ("True", "False")


def test_every_python_block_in_the_docs_runs():
    for page in PAGES[1:]:
        for i, block in enumerate(_blocks(page, "python")):
            exec(compile(block, f"{os.path.basename(page)} block {i}", "exec"), {})


def test_readme_is_a_guide():
    text = open(os.path.join(ROOT, "README.md")).read()
    assert len(text.splitlines()) <= 300
    for page in ("tuning", "scenarios", "arms", "analysis", "identify", "export", "performance",
                 "reliability"):
        assert f"docs/{page}.md" in text and os.path.exists(os.path.join(ROOT, "docs", f"{page}.md"))
    for link in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not link.startswith("http"):
            assert os.path.exists(os.path.join(ROOT, link)), link


def test_every_command_in_the_docs_takes_its_flags():
    from tuning.optimize import config_from_args

    commands = _commands()
    assert any(m == "tuning.optimize" for _, m, _ in commands)
    for page, module, argv in commands:
        if module == "tuning.optimize":
            if "--config" in argv:
                continue  # names a file of a previous run
            try:
                config_from_args(argv)
            except SystemExit as exc:
                pytest.fail(f"{page}: python -m tuning.optimize {' '.join(argv)}: exit {exc.code}")
        elif module.startswith(("experiments.", "jaxarm.", "tuning.")):
            path = os.path.join(ROOT, *module.split(".")) + ".py"
            assert os.path.exists(path), f"{page}: no module {module}"
            source = open(path).read()
            if module.startswith("experiments."):
                source += open(os.path.join(ROOT, "experiments", "_common.py")).read()
            for flag in (a.split("=")[0] for a in argv if a.startswith("--") and a != "--"):
                assert f'"{flag}"' in source, f"{page}: {module} has no flag {flag}"
        elif module not in ("pytest", "venv", "pip"):
            pytest.fail(f"{page}: unknown module {module}")


def test_every_toml_block_in_the_docs_is_a_valid_configuration_in_current_names(tmp_path):
    import warnings

    from tuning.config import TuneConfig
    from tuning.options import DeprecatedOption

    blocks = [(page, b) for page in PAGES for b in _blocks(page, "toml")]
    assert blocks
    for i, (page, block) in enumerate(blocks):
        path = tmp_path / f"{i}.toml"
        path.write_text(block)
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecatedOption)  # the docs show the current spelling
            TuneConfig.from_toml(str(path)).validate()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecatedOption)
        from tuning.optimize import config_from_args

        for page, module, argv in _commands():
            if module == "tuning.optimize" and "--config" not in argv:
                config_from_args(argv)
