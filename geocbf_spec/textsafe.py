"""User text shown on a terminal or in a figure: control characters made visible, length bounded.

Spec names, constraint names, file names and campaign names come from files that may have been
received from someone else. Printed raw, a name holding ``"\\x1b[2J"`` clears the screen, ``"\\r"``
overwrites the line before it and ``"\\n"`` forges a line of output; a lone surrogate cannot even
be encoded. :func:`for_terminal` writes every such character as the escape ``repr`` would use
(``\\n``, ``\\x1b``, ``\\u202e``), keeps everything else (accents, CJK, emoji) as it is, and cuts
very long text with a note of how much was left out.
"""

from __future__ import annotations

import sys

__all__ = [
    "MAX_SHOWN_MESSAGE",
    "MAX_SHOWN_TEXT",
    "for_terminal",
    "message_for_terminal",
    "shown_value",
    "tolerant_streams",
]

MAX_SHOWN_TEXT = 1000
"""Characters of one piece of user text shown on a terminal before it is cut (``... (N more
characters)``). Spec and constraint names are shorter (``spec.models.MAX_NAME_LENGTH``)."""

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(ch: str) -> str:
    if ch in _NAMED:
        return _NAMED[ch]
    o = ord(ch)
    if o < 0x100:
        return f"\\x{o:02x}"
    if o < 0x10000:
        return f"\\u{o:04x}"
    return f"\\U{o:08x}"


def for_terminal(
    text: object, limit: int | None = MAX_SHOWN_TEXT, *, keep_newlines: bool = False
) -> str:
    """``text`` as safe terminal output.

    Every character that ``str.isprintable`` rejects except the space (C0 and C1 controls incl.
    NUL, ESC, CR, LF, DEL; format characters such as the bidirectional overrides; line and
    paragraph separators; lone surrogates) is replaced by its ``repr`` escape. Text longer than
    ``limit`` characters (None: no limit) is cut and ends with ``... (N more characters)``.

    Parameters
    ----------
    keep_newlines
        Keep ``"\\n"`` as a line break (for messages made of several lines); every other
        control character is still escaped.
    """
    s = str(text)
    cut = 0
    if limit is not None and len(s) > limit:
        s, cut = s[:limit], len(s) - limit
    if keep_newlines:
        s = "\n".join(for_terminal(part, None) for part in s.split("\n"))
    elif not s.isprintable():
        s = "".join(ch if ch.isprintable() else _escape(ch) for ch in s)
    if cut:
        s += f"... ({cut} more characters)"
    return s


MAX_SHOWN_MESSAGE = 20_000
"""Characters of one error message shown on a terminal before it is cut."""


def message_for_terminal(exc: BaseException) -> str:
    """The message of ``exc`` for stderr: one line, control characters escaped, bounded.

    The one message made of several lines on purpose, the spec loader's list of problems (a
    :class:`~geocbf_spec.errors.SpecError` with several ``errors``), keeps its line breaks; the
    spec's file name in it (``exc.file``, the only raw user text there: values are quoted) is
    escaped first, so that a file name cannot add a line.
    """
    msg = str(exc)
    errors, file = getattr(exc, "errors", None), getattr(exc, "file", None)
    if isinstance(errors, list) and len(errors) > 1:
        if isinstance(file, str) and file:
            msg = msg.replace(file, for_terminal(file, None))
        return for_terminal(msg, MAX_SHOWN_MESSAGE, keep_newlines=True)
    return for_terminal(msg, MAX_SHOWN_MESSAGE)


def tolerant_streams() -> None:
    """Make stdout and stderr write any character they cannot encode as a backslash escape.

    A name in a script the terminal's encoding lacks (``PYTHONIOENCODING=ascii``, a C locale
    without UTF-8) would otherwise raise ``UnicodeEncodeError`` in the middle of the output.
    """
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError):  # a closed or detached stream: leave it
                pass


def shown_value(x: object, limit: int = 60) -> str:
    """``repr`` of a user-given value for a message: shortened (a 250-digit seed does not fill
    the terminal) and, for anything but plain numbers, lists and tuples, tagged with its type."""
    try:
        r = repr(x)
    except ValueError:  # an int beyond sys.get_int_max_str_digits()
        r = f"an integer of about {int(x.bit_length() * 0.30103) + 1} digits"  # type: ignore[attr-defined]
    kind = "" if isinstance(x, int | float | tuple | list) else f" ({type(x).__name__})"
    if isinstance(x, bool):
        kind = " (bool)"
    if len(r) > limit:
        r = r[: limit - 3] + f"... ({len(r)} characters)"
    return r + kind
