"""The README's settings tables are what the settings models say (service.docs)."""

from pathlib import Path

import pytest

from service.docs import render, settings_table
from service.settings import CentreSettings

README = Path(__file__).parents[3] / "README.md"


def test_readme_settings_tables_match_the_models() -> None:
    text = README.read_text(encoding="utf-8")
    assert render(text) == text, "run: python -m service.docs README.md"


def test_every_centre_field_is_in_the_table() -> None:
    table = settings_table(CentreSettings)
    for name in CentreSettings.model_fields:
        assert f"`RSSI_{name.upper()}`" in table


def test_render_needs_the_markers() -> None:
    with pytest.raises(ValueError, match="no <!-- settings:centre --> markers"):
        render("no tables here")
