"""Equation decoupling: the KO / KOI matrices and their coupling groups.

Paper, Eqs. (2b)-(2e) and (3):  x' = f(KO∘x + KOI∘y, u, θ).  Rules (2c) and (2d)
make KO an equivalence relation on the states, i.e. a partition of the states
into *coupling groups*; a state's equation sees the integrated states of its own
group and the measured states of all other groups.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


class Coupling:
    """A coupling of the state equations, held as KO (and KOI = 1 - KO).

    Build one with :meth:`coupled`, :meth:`decoupled`, :meth:`decouple`,
    :meth:`from_groups` or :meth:`from_matrix`.  A Coupling is immutable and
    hashable, so it can be a static argument of a jitted function.
    """

    __slots__ = ("_states", "_groups")

    def __init__(self, states: Sequence[str], groups: Sequence[Sequence[int]]):
        states = _check_states(states)
        n = len(states)
        seen: dict[int, int] = {}
        for g, group in enumerate(groups):
            if len(group) == 0:
                raise ValueError(f"coupling groups: group {g} is empty")
            for i in group:
                if not isinstance(i, (int, np.integer)) or not 0 <= i < n:
                    raise ValueError(f"coupling groups: state index {i!r} is not in 0..{n - 1}")
                if int(i) in seen:
                    raise ValueError(
                        f"coupling groups: state {states[i]!r} is in group {seen[int(i)]} "
                        f"and group {g}; the groups must be disjoint"
                    )
                seen[int(i)] = g
        missing = [states[i] for i in range(n) if i not in seen]
        if missing:
            raise ValueError(f"coupling groups: states {missing} are in no group")
        # Canonical order: groups sorted by their first state, states sorted within.
        canon = sorted((tuple(sorted(int(i) for i in grp)) for grp in groups), key=lambda g: g[0])
        self._states = states
        self._groups = tuple(canon)

    # -- constructors ------------------------------------------------------------
    @classmethod
    def coupled(cls, states: Sequence[str]) -> Coupling:
        """Completely coupled: KOI = 0, the classical output error model."""
        states = _check_states(states)
        return cls(states, [tuple(range(len(states)))])

    @classmethod
    def decoupled(cls, states: Sequence[str]) -> Coupling:
        """Completely decoupled: KO = I, every equation integrated on its own."""
        states = _check_states(states)
        return cls(states, [(i,) for i in range(len(states))])

    @classmethod
    def decouple(cls, states: Sequence[str], decoupled: str | Iterable[str]) -> Coupling:
        """Decouple the named states, each on its own; the others stay coupled.

        ``Coupling.decouple(states, "q")`` is the paper's "q equation decoupled".
        """
        states = _check_states(states)
        if not isinstance(decoupled, (str, Iterable)):
            raise TypeError(f"decoupled states: expected a state name or a list of names, got {decoupled!r}")
        names = [decoupled] if isinstance(decoupled, str) else list(decoupled)
        idx = [_index(states, s, "decoupled states") for s in names]
        rest = tuple(i for i in range(len(states)) if i not in idx)
        return cls(states, [(i,) for i in idx] + ([rest] if rest else []))

    @classmethod
    def from_groups(cls, states: Sequence[str], groups: Iterable[Iterable[str]]) -> Coupling:
        """From groups of state names; states named in no group form groups of one."""
        states = _check_states(states)
        if isinstance(groups, str) or not isinstance(groups, Iterable):
            raise TypeError(f"coupling groups: expected a list of groups of state names, got {groups!r}")
        groups = list(groups)
        for grp in groups:
            if isinstance(grp, str) or not isinstance(grp, Iterable):
                raise TypeError(f"coupling groups: each group must be a list of state names, got {grp!r}")
        named = [[_index(states, s, "coupling groups") for s in grp] for grp in groups]
        used = {i for grp in named for i in grp}
        named += [[i] for i in range(len(states)) if i not in used]
        return cls(states, named)

    @classmethod
    def from_matrix(cls, states: Sequence[str], KO, KOI=None) -> Coupling:
        """From a 0/1 matrix KO (and optionally KOI), checked against rules (2b)-(2e)."""
        states = _check_states(states)
        n = len(states)
        KO = _matrix("KO", KO, n)
        if KO.shape != (n, n):
            raise ValueError(f"KO: shape {KO.shape} does not match {n} states")
        bad = np.argwhere((KO != 0) & (KO != 1))
        if bad.size:
            i, j = bad[0]
            raise ValueError(f"KO violates rule (2b) KO(i,j) in {{0,1}}: KO[{i},{j}] = {KO[i, j]}")
        KO = KO.astype(np.int8)
        bad = np.flatnonzero(np.diag(KO) != 1)
        if bad.size:
            raise ValueError(f"KO violates rule (2c) KO(i,i) = 1: at i = {bad.tolist()}")
        for i in range(n):
            ones = np.flatnonzero(KO[i])
            sub = KO[np.ix_(ones, ones)]
            if not sub.all():
                a, b = np.argwhere(sub == 0)[0]
                j, k = int(ones[a]), int(ones[b])
                raise ValueError(
                    "KO violates rule (2d) KO(i,j) = KO(i,k) = 1 => KO(j,k) = 1: "
                    f"KO[{i},{j}] = KO[{i},{k}] = 1 but KO[{j},{k}] = 0 (i,j,k = {i},{j},{k})"
                )
        if KOI is not None:
            KOI = _matrix("KOI", KOI, n)
            if KOI.shape != (n, n):
                raise ValueError(f"KOI: shape {KOI.shape} does not match {n} states")
            bad = np.argwhere(KOI != 1 - KO)
            if bad.size:
                i, j = bad[0]
                raise ValueError(
                    f"KOI violates rule (2e) KOI(i,j) = 1 - KO(i,j): KOI[{i},{j}] = {KOI[i, j]}, "
                    f"KO[{i},{j}] = {KO[i, j]}"
                )
        groups = {tuple(np.flatnonzero(KO[i]).tolist()) for i in range(n)}
        return cls(states, sorted(groups))

    # -- views -------------------------------------------------------------------
    @property
    def states(self) -> tuple[str, ...]:
        return self._states

    @property
    def groups(self) -> tuple[tuple[int, ...], ...]:
        """The coupling groups as tuples of state indices."""
        return self._groups

    @property
    def group_names(self) -> tuple[tuple[str, ...], ...]:
        return tuple(tuple(self._states[i] for i in g) for g in self._groups)

    @property
    def KO(self) -> np.ndarray:
        """KO(i,j) = 1 where states i and j are in the same coupling group."""
        n = len(self._states)
        ko = np.zeros((n, n), dtype=np.int8)
        for g in self._groups:
            ko[np.ix_(g, g)] = 1
        return ko

    @property
    def KOI(self) -> np.ndarray:
        """KOI = 1 - KO: where the measured state replaces the integrated one."""
        return (1 - self.KO).astype(np.int8)

    @property
    def masks(self) -> np.ndarray:
        """(n_groups, n_states) 0/1 membership of each state in each group."""
        m = np.zeros((len(self._groups), len(self._states)), dtype=np.float64)
        for g, grp in enumerate(self._groups):
            m[g, list(grp)] = 1.0
        return m

    @property
    def is_coupled(self) -> bool:
        return len(self._groups) == 1

    @property
    def is_decoupled(self) -> bool:
        return len(self._groups) == len(self._states)

    @property
    def substituted_states(self) -> tuple[str, ...]:
        """States whose measurements enter some other group's equations."""
        return () if self.is_coupled else self._states

    @property
    def label(self) -> str:
        """Short name: 'coupled', 'decoupled', 'q decoupled' or the groups."""
        if self.is_coupled:
            return "coupled"
        if self.is_decoupled:
            return "decoupled"
        singles = [g for g in self.group_names if len(g) == 1]
        if len(self._groups) == len(singles) + 1:
            return ",".join(s[0] for s in singles) + " decoupled"
        return " | ".join("{" + ",".join(g) + "}" for g in self.group_names)

    def for_states(self, states: Sequence[str]) -> Coupling:
        """This coupling checked against a model's state names."""
        if tuple(states) != self._states:
            raise ValueError(
                f"coupling: built for states {list(self._states)}, the model has {list(states)}"
            )
        return self

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Coupling)
            and self._states == other._states
            and self._groups == other._groups
        )

    def __hash__(self) -> int:
        return hash((self._states, self._groups))

    def __repr__(self) -> str:
        return f"Coupling({self.label}: {list(self.group_names)})"


def resolve_coupling(spec, states: Sequence[str]) -> Coupling:
    """A Coupling from a Coupling, 'coupled', 'decoupled', or a list of groups."""
    if isinstance(spec, Coupling):
        return spec.for_states(states)
    if isinstance(spec, str):
        if spec in ("coupled", "completely coupled"):
            return Coupling.coupled(states)
        if spec in ("decoupled", "completely decoupled"):
            return Coupling.decoupled(states)
        if spec.endswith(" decoupled"):
            return Coupling.decouple(states, [s.strip() for s in spec[:-10].split(",")])
        raise ValueError(
            f"coupling: {spec!r} is not 'coupled', 'decoupled' or '<states> decoupled'"
        )
    if isinstance(spec, Iterable):
        return Coupling.from_groups(states, spec)
    raise TypeError(f"coupling: expected a Coupling, a string or groups, got {type(spec).__name__}")


def _matrix(field: str, value, n: int) -> np.ndarray:
    """A square numeric matrix, or an error naming the field."""
    try:
        out = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{field}: expected a {n}x{n} matrix of 0s and 1s, got {value!r}") from None
    if out.shape != (n, n):
        raise ValueError(f"{field}: shape {out.shape} does not match {n} states")
    return out


def _check_states(states) -> tuple[str, ...]:
    if isinstance(states, str) or not isinstance(states, Iterable):
        raise TypeError("states: expected a sequence of state names")
    states = tuple(states)
    if not states or not all(isinstance(s, str) for s in states):
        raise TypeError("states: expected a non-empty sequence of strings")
    if len(set(states)) != len(states):
        raise ValueError(f"states: duplicate names in {list(states)}")
    return states


def _index(states: tuple[str, ...], name: str, field: str) -> int:
    try:
        return states.index(name)
    except ValueError:
        raise ValueError(f"{field}: unknown state {name!r}; states are {list(states)}") from None
