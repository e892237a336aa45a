"""Named parts of a flat observation: :class:`StateLayout`.

A model-based learner reads some of an observation's entries for some purposes: the reward model
the object's position, the information gain the object and the touch, a derived feature the
object minus the tool. Written as indices, those choices silently shift when the layout does (a
yaw inserted at index 10 moves every later feature). A layout names the parts once, where the
observation is made, and everything else asks for parts by name.

An env declares its state's parts with a ``state_parts`` attribute (``{name: indices}``, parts
may overlap: ``object`` can hold ``object_position``), or by a ``Dict`` observation space whose
``Box`` entries are concatenated in order (each key a part). :meth:`StateLayout.from_env` reads
either; :meth:`StateLayout.append` names the features a pipeline adds after the state.

A learner's choices can then be written once for many tasks when each task says which of its
parts fill a role: a ``part_groups`` attribute (``{group: (part names)}``) names groups of
parts, which may be parts a pipeline appends later (``touch``). The push tasks' ``reward`` group
is ``object_position``, the screwing task's is everything it has (``tool`` and ``touch``), so
``reward_input_dims: [reward]`` serves both. A group is resolved where it is asked for, against
the parts the layout has by then; an empty group stands for no entries.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence

import numpy as np
from gymnasium import spaces

__all__ = ["StateLayout"]


class StateLayout(Mapping):
    """The named parts of a ``size``-entry observation vector, each a tuple of indices.

    Args:
        parts: ``{name: indices}``; an index is an ``int`` or a sequence of them. Parts may
            overlap (a part and its members), none may be empty or reach beyond ``size``.
        size: the observation's length.
        groups: ``{name: (part names)}``, names that stand for other parts, resolved when
            asked for (so they may name parts appended later); an empty group is no entries.

    Example:
        >>> layout = StateLayout({"tool": [0, 1], "object": [2, 3]}, size=4)
        >>> layout = layout.append("touch", 3)  # features appended after the state
        >>> layout.indices(["object", "touch"])
        [2, 3, 4, 5, 6]
        >>> layout.indices([0, "tool"])  # indices pass through, repeats are dropped
        [0, 1]
        >>> try:
        ...     layout.indices(["goal"], "info_gain_dims")
        ... except ValueError as error:
        ...     print(str(error).replace("; ", ";\\n"))
        info_gain_dims names a part 'goal' that the observation does not declare;
        its parts: tool [0, 1], object [2, 3], touch [4, 5, 6]
        >>> parts = {"tool": [0, 1], "object": [2, 3]}
        >>> roles = StateLayout(parts, 4, groups={"reward": ["object"]})
        >>> roles.indices(["reward", "tool"])
        [2, 3, 0, 1]
    """

    def __init__(
        self,
        parts: Mapping[str, int | Sequence[int]],
        size: int,
        groups: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        size = int(size)
        if size < 0:
            raise ValueError(f"a layout's size must be >= 0, got {size}")
        self.size = size
        self._parts: dict[str, tuple[int, ...]] = {}
        for name, indices in parts.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"a part's name must be a non-empty string, got {name!r}")
            flat = (indices,) if isinstance(indices, (int, np.integer)) else tuple(indices)
            if not flat:
                raise ValueError(f"part {name!r} has no indices")
            for i in flat:
                if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                    raise ValueError(f"part {name!r}: index {i!r} is not an integer")
                if not 0 <= i < size:
                    raise ValueError(
                        f"part {name!r}: index {i} is outside the {size}-entry observation"
                    )
            self._parts[name] = tuple(int(i) for i in flat)
        self.groups: dict[str, tuple[str, ...]] = {}
        for name, members in (groups or {}).items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"a group's name must be a non-empty string, got {name!r}")
            if name in self._parts:
                raise ValueError(f"group {name!r} has the name of a part")
            members = (members,) if isinstance(members, str) else tuple(members)
            if not all(isinstance(m, str) and m for m in members):
                raise ValueError(f"group {name!r} must list parts by name, got {list(members)}")
            self.groups[name] = members

    @classmethod
    def from_env(cls, env) -> StateLayout:
        """The layout a Gymnasium env declares.

        ``env.unwrapped.state_parts`` (``{name: indices}`` into its state vector) where it has
        one, else the keys of a ``Dict`` observation space of 1-D or scalar ``Box`` entries,
        concatenated in the space's order. A ``Box`` observation without ``state_parts``
        has no names: give indices then. ``env.unwrapped.part_groups``, where it has one,
        gives the groups.
        """
        unwrapped = getattr(env, "unwrapped", env)
        space = env.observation_space
        declared = getattr(unwrapped, "state_parts", None)
        groups = getattr(unwrapped, "part_groups", None)
        if isinstance(space, spaces.Dict) and "state" in space.spaces:
            box = space["state"]  # the tasks' layout: a "state" vector beside images
        elif isinstance(space, spaces.Dict) and declared is None:
            parts, start = {}, 0
            for key, sub in space.spaces.items():
                if not isinstance(sub, spaces.Box) or len(sub.shape) > 1:
                    raise ValueError(
                        f"observation entry {key!r} is {sub}, not a 1-D Box: a Dict observation "
                        "names its parts by Box entries that concatenate into one vector"
                    )
                width = int(np.prod(sub.shape)) if sub.shape else 1
                parts[key] = tuple(range(start, start + width))
                start += width
            return cls(parts, start, groups)
        else:
            box = space
        if not isinstance(box, spaces.Box) or len(box.shape) != 1:
            raise ValueError(f"the state must be a 1-D Box to name its parts, got {box}")
        return cls(declared or {}, box.shape[0], groups)

    def append(self, name: str, width: int, members: Sequence[str] = ()) -> StateLayout:
        """This layout with ``width`` entries more, after the last, named ``name``.

        ``members`` (``width`` names, optional): each appended entry as a part of its own too
        (the touch's ``mu_x``, ``sigma``, ...).
        """
        width = int(width)
        if width < 1:
            raise ValueError(f"appending {name!r}: width must be >= 1, got {width}")
        if name in self._parts or name in self.groups:
            raise ValueError(f"the layout has a part {name!r} already")
        new = range(self.size, self.size + width)
        parts = dict(self._parts, **{name: tuple(new)})
        if members:
            if len(members) != width:
                raise ValueError(f"{name!r}: {len(members)} member names for {width} entries")
            for member, i in zip(members, new, strict=True):
                if member in parts or member in self.groups:
                    raise ValueError(f"the layout has a part {member!r} already")
                parts[member] = (i,)
        return StateLayout(parts, self.size + width, self.groups)

    def with_group(self, name: str, members: Sequence[str]) -> StateLayout:
        """This layout with a group more (or one replaced): ``name`` stands for ``members``."""
        if name in self._parts:
            raise ValueError(f"the layout has a part {name!r} already")
        return StateLayout(self._parts, self.size, {**self.groups, name: tuple(members)})

    def parts_of(self, name: str, what: str = "", _seen: tuple[str, ...] = ()) -> tuple[str, ...]:
        """The parts a group stands for, its groups resolved (a part stands for itself), each
        checked to exist."""
        if name in self._parts:
            return (name,)
        if name not in self.groups:
            prefix = f"{what} " if what else ""
            via = f" (through the group {_seen[0]!r})" if _seen else ""
            raise ValueError(
                f"{prefix}names a part {name!r}{via} that the observation does not "
                f"declare; its parts: {self.describe()}"
            )
        if name in _seen:
            raise ValueError(f"group {name!r} names itself, through {list(_seen)}")
        members: list[str] = []
        for member in self.groups[name]:
            members += self.parts_of(member, what, (*_seen, name))
        return tuple(members)

    def indices(self, names: str | int | Sequence[str | int], what: str = "") -> list[int]:
        """The indices of parts named (or indices given) in ``names``, in order, each once.

        ``what`` names the setting that asks, for the error: a part the layout lacks, or an
        index outside the observation, is refused naming the declared parts.
        """
        if isinstance(names, (str, int, np.integer)):
            names = [names]
        prefix = f"{what} " if what else ""
        out: list[int] = []
        for name in names:
            if isinstance(name, bool):
                raise ValueError(f"{prefix}has {name!r}, neither a part's name nor an index")
            if isinstance(name, (int, np.integer)):
                if not 0 <= name < self.size:
                    raise ValueError(
                        f"{prefix}names index {name}, outside the {self.size}-entry "
                        f"observation; its parts: {self.describe()}"
                    )
                found: tuple[int, ...] = (int(name),)
            elif isinstance(name, str):
                found = tuple(i for part in self.parts_of(name, what) for i in self._parts[part])
            else:
                raise ValueError(f"{prefix}has {name!r}, neither a part's name nor an index")
            out += [i for i in found if i not in out]
        return out

    def describe(self) -> str:
        """``name [indices], ...``: what the layout declares, for messages."""
        if not self._parts:
            return f"none named (indices 0-{self.size - 1} only)"
        parts = [f"{name} {list(ix)}" for name, ix in self._parts.items()]
        groups = [f"{name} = [{', '.join(members)}]" for name, members in self.groups.items()]
        return ", ".join(parts + groups)

    def __getitem__(self, name: str) -> tuple[int, ...]:
        if name not in self._parts:
            raise KeyError(f"no part {name!r}; the observation declares: {self.describe()}")
        return self._parts[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._parts)

    def __len__(self) -> int:
        return len(self._parts)

    def __repr__(self) -> str:
        return f"StateLayout({self.describe()}; size={self.size})"
