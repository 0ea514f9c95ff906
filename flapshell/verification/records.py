"""One verification record: a computed quantity against an independent, cited reference."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Record:
    """A computed value compared with a reference value.

    ``rel_error`` is ``|computed - reference| / |reference|`` (or the absolute error when the
    reference is zero, with ``tolerance`` then read as absolute); ``passed`` is
    ``rel_error <= tolerance``.
    """

    name: str
    quantity: str
    reference: float
    computed: float
    tolerance: float
    source: str

    @property
    def rel_error(self) -> float:
        """|computed - reference| / |reference|, or the absolute error for a zero reference."""
        err = abs(self.computed - self.reference)
        return err / abs(self.reference) if self.reference != 0.0 else err

    @property
    def passed(self) -> bool:
        """Whether ``rel_error <= tolerance``."""
        return bool(self.rel_error <= self.tolerance)

    def to_dict(self) -> dict:
        """The record's fields as a dict, with ``rel_error`` and ``passed`` added."""
        d = asdict(self)
        d["rel_error"] = self.rel_error
        d["passed"] = self.passed
        return d


def records_table(records: list[Record]) -> str:
    """Plain-text table of records, one line each."""
    header = f"{'name':<44} {'quantity':<22} {'reference':>12} {'computed':>12} {'rel_err':>9} {'tol':>8}  ok"
    lines = [header, "-" * len(header)]
    for r in records:
        lines.append(
            f"{r.name:<44.44} {r.quantity:<22.22} {r.reference:>12.5g} {r.computed:>12.5g} "
            f"{r.rel_error:>9.2e} {r.tolerance:>8.1e}  {'yes' if r.passed else 'NO'}"
        )
    n_ok = sum(r.passed for r in records)
    lines.append(f"{n_ok} passed, {len(records) - n_ok} failed")
    return "\n".join(lines)
