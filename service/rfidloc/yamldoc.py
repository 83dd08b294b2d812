"""Reading site and scenario documents: one-line errors that name the file, line and column.

PyYAML's own messages span several lines and name ``<unicode string>``; pydantic's list
each error over three lines with a URL. A person editing a file needs one line saying where
and what: ``site.yaml:4:5: mapping values are not allowed here``,
``site.yaml: readers.0.antennas: Field required``.
"""

from __future__ import annotations

from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class DocumentError(ValueError):
    """A document that cannot be read: the message is one line, starting with its source."""


def parse_yaml(text: str, source: str) -> Any:
    """``text`` parsed as YAML (JSON is YAML), or :class:`DocumentError` naming the position."""
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        problem = exc.problem or exc.context or "not valid YAML"
        context = f" ({exc.context})" if exc.context and exc.problem else ""
        mark = exc.problem_mark or exc.context_mark
        ended = "<stream end>" in problem or "end of stream" in problem
        if ended and exc.context and exc.context_mark is not None:
            # an unclosed bracket or quote: point at where it opened, not past the last line
            mark = exc.context_mark
            what = exc.context.removeprefix("while parsing ").removeprefix("while scanning ")
            problem, context = f"{what} opened here is not closed by the end of the file", ""
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        raise DocumentError(f"{where}: {problem}{context}") from None
    except yaml.YAMLError as exc:  # e.g. a character YAML does not allow
        raise DocumentError(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from None


def validation_summary(exc: ValidationError, max_errors: int = 5) -> str:
    """The first ``max_errors`` errors as ``field.path: message``, joined by ``; ``."""
    parts = []
    errors = exc.errors()
    for err in errors[:max_errors]:
        loc = ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    if len(errors) > max_errors:
        parts.append(f"and {len(errors) - max_errors} more")
    return "; ".join(parts)


def validate_document(
    model: type[M], doc: Any, source: str, what: str, error: type[ValueError] = DocumentError
) -> M:
    """``doc`` (parsed YAML) validated as ``model``, or ``error`` naming ``source`` and the
    field; ``what`` names the document in the error for anything but a mapping."""
    if not isinstance(doc, dict):
        raise error(f"{source}: {what} is a mapping, got {type(doc).__name__}")
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        raise error(f"{source}: {validation_summary(exc)}") from None
