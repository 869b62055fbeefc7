"""The package's face: the public names import from ``proprioterrain`` itself, lazily, as the same objects."""

from __future__ import annotations

import subprocess
import sys

import proprioterrain
from proprioterrain import FCQSelector, Recording, StreamingClassifier, TerrainClassifier, train


def test_public_names_are_the_modules_own() -> None:
    from proprioterrain import model, selection, signals, streaming

    assert FCQSelector is selection.FCQSelector and StreamingClassifier is streaming.StreamingClassifier
    assert TerrainClassifier is model.TerrainClassifier and train is model.train and Recording is signals.Recording
    for name in proprioterrain.__all__:
        assert getattr(proprioterrain, name) is not None, name
    assert set(proprioterrain.__all__) <= set(dir(proprioterrain))


def test_unknown_name_is_an_attribute_error() -> None:
    try:
        proprioterrain.no_such_name  # noqa: B018
    except AttributeError as err:
        assert "no_such_name" in str(err)
    else:
        raise AssertionError("no AttributeError")


def test_importing_the_package_stays_light() -> None:
    code = "import sys, proprioterrain, proprioterrain.cli; print('sklearn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
