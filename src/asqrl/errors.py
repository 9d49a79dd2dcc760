"""The one exception type that asqrl raises for bad input.

The command line turns it into a one-line message and a non-zero exit; library
users can catch it (it is also a ``ValueError``).
"""

from __future__ import annotations


class AsqError(ValueError):
    """Input that asqrl cannot work with; the message names the problem."""
