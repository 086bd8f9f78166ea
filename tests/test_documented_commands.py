"""Every ``python -m experiments...`` command line in the documentation parses, and every training
command gives a valid configuration (README.md, RESULTS.md, BENCHMARKS.md: code blocks and inline
code). Placeholders (``RUN_DIR``) stand as written and optional parts (``[--search]``) are kept,
so the longest documented form is the one checked. Running them is ``test_cli.py``'s job (the
main commands, in miniature); this catches a flag or a flag combination that the code no longer
accepts, such as a search switch that leaves a preset invalid."""
from __future__ import annotations

import argparse
import importlib
import os
import re
import shlex

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ("README.md", "RESULTS.md", "BENCHMARKS.md")
_CMD = re.compile(r"python -m (experiments\.[a-z_0-9]+)((?:[ \t]+[^\s`#|&;]+)*)")


def _split(text: str) -> tuple[list[str], str]:
    """(shell code blocks, the prose outside every fenced block)."""
    blocks, prose, lang, cur = [], [], None, []
    for line in text.split("\n"):
        if line.lstrip().startswith("```"):
            if lang is None:
                lang, cur = line.strip()[3:].strip(), []
            else:
                if lang in ("", "bash", "sh", "shell"):
                    blocks.append("\n".join(cur).replace("\\\n", " "))
                lang = None
        elif lang is None:
            prose.append(line)
        else:
            cur.append(line)
    return blocks, "\n".join(prose)


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """(document, module, argv) for each distinct documented command line. In prose, a module
    named without arguments is a reference to it, not a command line."""
    out, seen = [], set()
    for doc in DOCS:
        path = os.path.join(ROOT, doc)
        if not os.path.exists(path):
            continue
        blocks, prose = _split(open(path).read())
        lines = [line.split("  #")[0] for b in blocks for line in b.split("\n")]
        inline = [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose, flags=re.S)]
        for line, in_prose in [(x, False) for x in lines] + [(x, True) for x in inline]:
            for m in _CMD.finditer(line):
                args = m.group(2).replace("[", " ").replace("]", " ").replace("...", " ")
                argv = shlex.split(args)
                key = (m.group(1), tuple(argv))
                if (in_prose and not argv) or key in seen:
                    continue
                seen.add(key)
                out.append((doc, m.group(1), argv))
    return out


COMMANDS = documented_commands()


def test_the_documentation_has_commands():
    modules = {m for _, m, _ in COMMANDS}
    assert len(COMMANDS) >= 20 and {"experiments.cc4_train", "experiments.cc4_eval"} <= modules


class _Parsed(Exception):
    pass


def _parse(module, argv, monkeypatch):
    """The module's own ``parse_args`` where it has one (with its checks), else its ``main`` up to
    the moment its parser has read the arguments."""
    mod = importlib.import_module(module)
    if hasattr(mod, "parse_args"):
        return mod.parse_args(argv)
    real = argparse.ArgumentParser.parse_args

    def stop(self, args=None, namespace=None):
        raise _Parsed(real(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    with pytest.raises(_Parsed) as e:
        mod.main(argv)
    return e.value.args[0]


@pytest.mark.parametrize("doc,module,argv", COMMANDS, ids=[f"{d}:{m[12:]} {' '.join(a)}"[:90] for d, m, a in COMMANDS])
def test_documented_command_parses(doc, module, argv, monkeypatch):
    try:
        args = _parse(module, argv, monkeypatch)
    except SystemExit as e:  # argparse's error exit
        pytest.fail(f"{doc}: `python -m {module} {' '.join(argv)}` is rejected (exit {e.code})")
    if module == "experiments.cc4_train" and not args.resume:
        cfg = importlib.import_module(module).build_config(args)
        if cfg.algo != "dqn_flat":
            cfg.resolved()
