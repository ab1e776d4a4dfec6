"""``sb3-paramact tuned``: the best trial of an rl-zoo3 study (``python -m rl_zoo3.train --optimize``) as YAML.

The entry written is the one rl-zoo3 and ``sb3-paramact compare --conf-file`` read: ``{env_id: settings}``, the
study's ``--conf-file`` entry with the trial's values over it, exactly as the trial trained (a head policy's
``policy_kwargs`` merged, rl-zoo3's replaced for other policies; a trial that drew no noise kept the file's)::

    sb3-paramact tuned logs/td3-param.log --study-name td3-param --algo td3 --env Pendulum-v1 \\
        --conf-file "$(sb3-paramact hyperparams td3)" --out best-param.yml

The study is read from its storage without running code from it; rl-zoo3's ``report_*.pkl``, a pickle, only with
``--trust-pickle``. Needs the ``zoo`` extra (rl-zoo3, Optuna).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import pickle
import re
import sqlite3
import stat
import sys
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from sb3_paramact.algorithms import ALGORITHMS
from sb3_paramact.common.arguments import CommandParser
from sb3_paramact.common.atomic import atomic_write_text
from sb3_paramact.common.extras import MissingExtraError, import_extra, report_missing_extra
from sb3_paramact.zoo.registry import conf_entry, read_conf_file
from sb3_paramact.zoo.settings import KNOWN_ALGOS, parse_policy_kwargs, validate_settings
from sb3_paramact.zoo.tuning import HEAD_SPACE, OWN_SPACES, UNUSED_PREFIX, convert_params, head_variant

_PROG = "sb3-paramact tuned"
_T = TypeVar("_T")


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        allow_abbrev=False,
        prog=_PROG,
        description="Write the best trial (or --trial N) of an rl-zoo3 --optimize study as an rl-zoo3 hyperparameter "
        "entry: the study's --conf-file entry with the trial's values, for rl-zoo3's and compare's --conf-file.",
    )
    parser.add_argument(
        "study",
        help="the study: rl-zoo3's --storage (a journal .log file or a database URL such as sqlite:///s.db), read "
        "without running code from it; or the report_*.pkl rl-zoo3 writes, with --trust-pickle only",
    )
    parser.add_argument("--study-name", help="the study's --study-name (needed when the storage holds several)")
    parser.add_argument("--algo", required=True, help="the study's --algo")
    parser.add_argument("--env", required=True, metavar="ENV_ID", help="the study's --env")
    parser.add_argument(
        "--conf-file",
        type=Path,
        help="the study's --conf-file (a YAML file; default: the packaged one of --algo)",
    )
    parser.add_argument("--trial", type=int, metavar="N", help="write trial N instead of the best (a finished one)")
    parser.add_argument(
        "--out", type=Path, help="the YAML file to write, replaced whole or kept as it was (default: print it)"
    )
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="read a report_*.pkl STUDY: a pickle, which runs any code it holds, so give only a file you wrote",
    )
    return parser


def load_study(study: str, study_name: str | None, trust_pickle: bool = False) -> Any:
    """The Optuna study of rl-zoo3's ``--storage`` (journal ``.log`` or database URL), or of a ``report_*.pkl``.

    A storage is read without running code from it, an SQLite file read-only; a missing file is refused, not
    created. A report is a pickle, which can run any code: it is read only with ``trust_pickle``.

    :param study: The journal file, the database URL or the report
    :param study_name: The study's name; needed when the storage holds several
    :param trust_pickle: Unpickle a ``.pkl`` report (the user wrote it); refused without
    :raises ValueError: naming ``study`` and what is wrong if it cannot be read, or if ``study_name`` is needed
    """
    optuna = import_extra("optuna", "zoo", "this command")
    if study.endswith(".pkl"):
        return _unpickled_study(optuna, study, trust_pickle)
    storage = _storage(optuna, study)
    names = _reading(study, lambda: optuna.get_all_study_names(storage=storage))
    if not names:
        raise ValueError(f"study {study!r} holds no Optuna study (an empty or unfinished storage)")
    if study_name is None and len(names) != 1:
        raise ValueError(f"--study-name is needed: the storage {study!r} holds the studies {names}")
    if study_name is not None and study_name not in names:
        raise ValueError(f"--study-name {study_name!r} is not in {study!r}, which holds {names}")
    return _reading(study, lambda: _loaded(optuna, study_name or names[0], storage))


def _loaded(optuna: Any, name: str, storage: Any) -> Any:
    loaded = optuna.load_study(study_name=name, storage=storage)
    # A database is read lazily: read it here, where its errors name the file.
    _ = loaded.get_trials(deepcopy=False), loaded.user_attrs
    return loaded


def _reading(study: str, read: Callable[[], _T]) -> _T:
    """``read()``, with any error of Optuna's storages (theirs, SQLAlchemy's, JSON's) as one line naming ``study``."""
    try:
        return read()
    except Exception as error:  # Optuna's storages raise their own errors (SQLAlchemy's, json's, KeyError, ...)
        raise ValueError(f"study {study!r} cannot be read as an Optuna storage: {_one_line(error)}") from None


def _one_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0]}" if lines else type(error).__name__


def _storage(optuna: Any, study: str) -> Any:
    """The Optuna storage of ``study``, a journal file or a database URL (an SQLite one opened read-only)."""
    if study.endswith(".log"):
        _check_file(study, study, "journal file")
        journal = optuna.storages.journal
        return _reading(study, lambda: optuna.storages.JournalStorage(journal.JournalFileBackend(study)))
    if "://" not in study:
        raise ValueError(
            f"study {study!r} is neither a journal .log file, a database URL (such as sqlite:///study.db) nor a "
            "report .pkl: give rl-zoo3's --storage"
        )
    if study.startswith("sqlite:"):
        return _read_only_sqlite(study)
    return study


def _check_file(study: str, path: str, what: str) -> None:
    """:raises ValueError: unless ``path`` is a regular file (a FIFO would block the reader, a folder fail in it)"""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ValueError(f"study {study!r}: no such {what} {path!r} (an existing study is read, none made)") from None
    except OSError as error:
        raise ValueError(f"study {study!r}: {path!r} cannot be read: {error.strerror or error}") from None
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a special file"
        raise ValueError(f"study {study!r}: {path!r} is {kind}, not a regular file (the {what} needed)")


def _read_only_sqlite(url: str) -> str:
    """``url`` opened read-only, once its file is checked to be an SQLite database with Optuna's tables.

    Optuna opens a missing file as a new database, and adds its tables to a database without them.
    """
    from sqlalchemy.engine import make_url  # Optuna's own dependency

    parsed = _reading(url, lambda: make_url(url))
    database = parsed.database
    if not database or database == ":memory:" or database.startswith("file:"):
        return url  # in memory (it holds no study), or SQLite's own URI form, which says its mode itself
    _check_file(url, database, "SQLite file")
    uri = "file:" + urllib.parse.quote(os.path.abspath(database))
    try:
        with contextlib.closing(sqlite3.connect(f"{uri}?mode=ro", uri=True)) as connection:
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.Error as error:
        raise ValueError(f"study {url!r}: {database!r} is not an SQLite database ({error})") from None
    if "studies" not in tables:
        raise ValueError(f"study {url!r}: the SQLite file {database!r} holds no Optuna study (no table 'studies')")
    read_only = parsed.set(database=uri, query={**parsed.query, "mode": "ro", "uri": "true"})
    return str(read_only.render_as_string(hide_password=False))


def _unpickled_study(optuna: Any, report: str, trust_pickle: bool) -> Any:
    if not trust_pickle:
        raise ValueError(
            f"study {report!r} is rl-zoo3's report, a pickle, and unpickling runs any code it holds: give the study's "
            "--storage instead (a journal .log file or a database URL), or --trust-pickle if you wrote the file"
        )
    _check_file(report, report, "report file")
    try:
        with open(report, "rb") as file:
            loaded = pickle.load(file)  # the user vouches for it (--trust-pickle)
    except Exception as error:  # unpickling raises whatever the pickle's classes raise
        raise ValueError(f"study {report!r} cannot be read as a pickle: {_one_line(error)}") from None
    if not isinstance(loaded, optuna.Study):
        raise ValueError(f"study {report!r} holds an object of type {type(loaded).__name__}, not an Optuna study")
    return loaded


def _chosen_trial(study: Any, number: int | None) -> Any:
    finished = [trial for trial in study.trials if trial.state.name == "COMPLETE"]
    if not finished:
        raise ValueError(f"the study {study.study_name!r} has no finished trial")
    if number is None:
        return study.best_trial
    chosen = next((trial for trial in finished if trial.number == number), None)
    if chosen is None:
        raise ValueError(f"--trial {number} is not a finished trial; finished: {[t.number for t in finished]}")
    return chosen


def study_policy(study: Any, entry: dict[str, Any]) -> str:
    """The policy the study trained: what rl-zoo3 recorded in it (``study.user_attrs``), else the entry's."""
    recorded = study.user_attrs.get("policy")
    if recorded is None:
        return str(entry["policy"])
    found = re.fullmatch(r"<class '([\w.]+)'>", recorded)  # a dotted path in the YAML, which rl-zoo3 imported
    return found.group(1) if found else str(recorded)


#: Keys of ``study.user_attrs`` that are no settings of the file as written: rl-zoo3's own record, and settings it
#: turns into objects (the noise into ``action_noise``, ``learning_rate`` into a schedule; ``policy``: see
#: :func:`study_policy`).
_NOT_COMPARED = frozenset({"command", "action_noise", "learning_rate", "policy"})


def check_same_settings(study: Any, entry: dict[str, Any]) -> None:
    """Check that ``entry`` holds the settings rl-zoo3 recorded when it made ``study`` (``str`` of each value).

    rl-zoo3 records the run's settings, ``-params`` applied, in ``study.user_attrs``, as text; a file or
    ``-params`` other than the study's would write settings it did not train with.

    :raises ValueError: naming the first setting that differs
    """
    for key, recorded in study.user_attrs.items():
        if key in _NOT_COMPARED:
            continue
        value = entry.get(key)
        if key == "policy_kwargs" and isinstance(value, str):
            value = parse_policy_kwargs(value)  # rl-zoo3 evals it: the same dict
        if key == "train_freq" and isinstance(value, list):
            value = tuple(value)  # as rl-zoo3 makes it
        if key not in entry or str(value) != recorded:
            written = f"{key}={value!r}" if key in entry else f"no {key}"
            raise ValueError(
                f"the study ran with {key}={recorded}, and the --conf-file entry has {written}: give the --conf-file "
                "the study ran with (and put its -params in a copy of it)"
            )


def recorded_option(command: str, option: str) -> str | None:
    """The value of ``option`` (``--algo``) in rl-zoo3's recorded command (the last one given, as argparse), else None.

    rl-zoo3 records ``" ".join(sys.orig_argv)``; algorithm names and env ids hold no spaces.
    """
    words, found = command.split(), None
    for word, following in zip(words, [*words[1:], None], strict=True):
        if word == option and following is not None:
            found = following
        elif word.startswith(option + "="):
            found = word[len(option) + 1 :]
    return found


def check_same_run(study: Any, algo: str, env_id: str) -> None:
    """Check ``algo`` and ``env_id`` against the ``--algo`` and ``--env`` of the command rl-zoo3 recorded in ``study``.

    :raises ValueError: naming the option, the study's value and the one given
    """
    command = study.user_attrs.get("command")
    if not isinstance(command, str):
        return  # not made by rl-zoo3's --optimize: nothing recorded to check
    for option, given in (("--algo", algo), ("--env", env_id)):
        recorded = recorded_option(command, option)
        if recorded is not None and recorded != given:
            raise ValueError(
                f"the study {study.study_name!r} ran with {option} {recorded} (rl-zoo3 recorded its command), and "
                f"{option} {given} was given: give {option} {recorded}"
            )


def _check_head(algo: str, policy: str, params: dict[str, Any]) -> None:
    drew = "param" if set(HEAD_SPACE) <= set(params) else None
    drew = "classic" if {UNUSED_PREFIX + name for name in HEAD_SPACE} <= set(params) else drew
    variant = head_variant(algo, policy)
    if drew != variant:
        what = {None: "no head values", "param": "the head's values", "classic": "the classic head's unused values"}
        raise ValueError(
            f"the trial drew {what[drew]} but the study's policy {policy} is "
            f"{'a ' + variant + ' head' if variant else 'no head policy'}: give the --algo and --conf-file it ran with"
        )


def tuned_entry(study: Any, algo: str, env_id: str, entries: dict[str, dict[str, Any]], trial: Any) -> dict[str, Any]:
    """The settings ``trial`` of ``study`` trained with: the ``--conf-file`` entry with the trial's values over it.

    :param study: The Optuna study
    :param algo: Its ``--algo``
    :param env_id: Its ``--env``
    :param entries: Its ``--conf-file``'s entries (:func:`~sb3_paramact.zoo.registry.read_conf_file`)
    :param trial: A finished trial of the study
    :raises ValueError: if the study ran another algorithm or env, the file has no entry for the env, or the trial
        does not fit the study's policy
    """
    check_same_run(study, algo, env_id)
    entry = conf_entry(entries, env_id)
    if entry is None:
        raise ValueError(f"the --conf-file has no entry for {env_id} (nor a default one); it has {list(entries)}")
    check_same_settings(study, entry)
    settings = copy.deepcopy(entry)
    settings["policy"] = study_policy(study, entry)
    _check_head(algo, settings["policy"], trial.params)
    own = settings.get("policy_kwargs") or {}
    own = parse_policy_kwargs(own) if isinstance(own, str) else own
    merge = head_variant(algo, settings["policy"]) is not None  # rl-zoo3 replaces the policy_kwargs of the others
    converted = convert_params(algo, trial.params, own if merge else None)
    if converted.get("noise_type", "") is None:  # rl-zoo3 then keeps the run's own noise
        converted.pop("noise_type")
        converted.pop("noise_std", None)
    settings.update(converted)
    if "policy_kwargs" in settings:
        settings["policy_kwargs"] = _yaml_policy_kwargs(settings["policy_kwargs"])
    return settings


def _source(value: Any) -> str:
    """``value`` as the Python source that rl-zoo3 ``eval``s (``nn``, ``th`` and ``np`` in scope)."""
    if isinstance(value, dict):
        return "dict(" + ", ".join(f"{key}={_source(item)}" for key, item in value.items()) + ")"
    if isinstance(value, (list, tuple)):
        inner = ", ".join(_source(item) for item in value)
        return f"[{inner}]" if isinstance(value, list) else f"({inner}{',' if len(value) == 1 else ''})"
    if isinstance(value, type):
        module = value.__module__
        for root, prefix in (("torch.nn", "nn"), ("torch.optim", "th.optim"), ("torch", "th"), ("numpy", "np")):
            if module == root or module.startswith(root + "."):
                return f"{prefix}.{value.__name__}"
        raise ValueError(f"policy_kwargs: the class {value!r} cannot be written for rl-zoo3 (nn, th and np only)")
    return repr(value)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    return value


def _has_class(value: Any) -> bool:
    if isinstance(value, dict):
        return any(_has_class(item) for item in value.values())
    if isinstance(value, (list, tuple)):
        return any(_has_class(item) for item in value)
    return isinstance(value, type)


def _yaml_policy_kwargs(policy_kwargs: Any) -> Any:
    """A YAML mapping (tuples as lists), or rl-zoo3's ``"dict(...)"`` string when it holds classes (``nn.ReLU``)."""
    if isinstance(policy_kwargs, str):
        return policy_kwargs
    return _source(policy_kwargs) if _has_class(policy_kwargs) else _plain(policy_kwargs)


def main(argv: list[str] | None = None) -> int:
    """Run ``sb3-paramact tuned``; returns the process exit code.

    :param argv: Arguments after the command name; ``sys.argv[1:]`` if None
    """
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    algos = sorted({*ALGORITHMS, *OWN_SPACES})
    if args.algo not in algos:
        parser.error(f"--algo must be one of {algos}, got {args.algo!r}")
    if args.conf_file is None and args.algo not in KNOWN_ALGOS:
        parser.error(f"--conf-file is needed for {args.algo}: the package has no hyperparameter file for it")
    try:
        import_extra("rl_zoo3.hyperparams_opt", "zoo", "this command")
        from sb3_paramact.zoo.registry import hyperparams_file

        conf_file = args.conf_file or hyperparams_file(args.algo)
        entries = read_conf_file(conf_file)
        study = load_study(args.study, args.study_name, args.trust_pickle)
        trial = _chosen_trial(study, args.trial)
        settings = tuned_entry(study, args.algo, args.env, entries, trial)
        if args.algo in KNOWN_ALGOS:
            validate_settings(args.algo, settings)  # what compare will read back
    except MissingExtraError as error:
        return report_missing_extra(_PROG, error)
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    header = (
        f"# Tuned: trial {trial.number} (value {trial.value:g}) of the study {study.study_name!r} in {args.study},\n"
        f"# over the {args.env} entry of {conf_file}; written by sb3-paramact tuned\n"
    )
    text = header + yaml.safe_dump({args.env: settings}, sort_keys=False)
    if args.out is None:
        print(text, end="")
        return 0
    try:
        atomic_write_text(args.out, text)
    except OSError as error:
        kept = "; the existing file is kept" if args.out.is_file() else ""
        parser.error(f"--out {str(args.out)!r} cannot be written: {error.strerror or error}{kept}")
    print(f"[tuned] trial {trial.number} (value {trial.value:g}) -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
