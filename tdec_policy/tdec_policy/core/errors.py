"""The user mistakes that the ``tdec`` command reports in one line with exit code 2, as argparse reports a
wrong option, instead of a traceback; each message names what is wrong and what to do."""

from __future__ import annotations


class UserError(Exception):
    """Base of the mistakes :func:`tdec_policy.cli.main` prints in one line (exit 2)."""
