"""The project's one error hierarchy.

Every error that says a user's input, file, device or configuration is wrong derives from
`HarError` (besides the built-in base it always had, so `except ValueError` in callers keeps
working). The CLI and `har live` print a HarError or an OSError as one line and exit 2; anything
else is a bug in har_utils and is shown with its traceback.
"""

from __future__ import annotations


class HarError(Exception):
    """A problem with the user's input, files, devices or configuration, said in one line."""


# What the CLI adds below the traceback of an exception that is not a HarError (CONTRIBUTING.md, "Errors").
REPORT_BUGS = 'please report it with the traceback above (CONTRIBUTING.md, "Errors")'
