"""Unknown-key checks for user configs, with a "did you mean" for near misses."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

from seqpgm.errors import ConfigError


def check_known_keys(
    given: Iterable[str], valid: Iterable[str], where: str, what: str = "key"
) -> None:
    """Raise a :class:`ConfigError` naming every key of ``given`` that is not in ``valid``.

    Each unknown key gets the closest valid key as a suggestion when one is close enough
    (``difflib``'s ratio ≥ 0.6), and the message lists all valid keys.

    Parameters
    ----------
    given, valid
        Key names from the user and the names that are accepted.
    where
        Where the keys came from (file and section), the start of the message.
    what
        What a key is called in the message ("key", "policy key", …).
    """
    valid_keys = sorted(set(valid))
    unknown = sorted(set(given) - set(valid_keys))
    if not unknown:
        return
    described = []
    for key in unknown:
        close = difflib.get_close_matches(key, valid_keys, n=1)
        described.append(f"{key!r} (did you mean {close[0]!r}?)" if close else repr(key))
    plural = "s" if len(unknown) > 1 else ""
    raise ConfigError(
        f"{where}: unknown {what}{plural} {', '.join(described)}; "
        f"valid {what}s: {', '.join(valid_keys)}"
    )
