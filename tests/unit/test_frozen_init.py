import dataclasses
import inspect

import pytest

from groundstation.core.controller import ControlTerms
from groundstation.core.frozen import fast_init
from groundstation.core.records import TickRecord
from groundstation.core.safety import Limited
from groundstation.core.setpoints import Reference
from groundstation.core.types import SetpointBatch, SwarmSnapshot, TargetState


@dataclasses.dataclass(frozen=True)
class _Plain:
    a: int
    b: float = 2.0
    c: object = dataclasses.field(default=None)

    def __post_init__(self):
        if self.c is None:
            object.__setattr__(self, "c", ("made", self.a))


_Fast = fast_init(dataclasses.make_dataclass("_Fast", [], bases=(_Plain,), frozen=True))


def test_fast_init_builds_what_the_dataclass_init_builds_and_stays_frozen():
    for args, kw in (((1,), {}), ((1, 3.0), {}), ((), {"a": 4, "c": 5}), ((7,), {"b": 0.5})):
        slow, fast = _Plain(*args, **kw), _Fast(*args, **kw)
        assert vars(fast) == vars(slow)
    fast_sig, slow_sig = inspect.signature(_Fast.__init__), inspect.signature(_Plain.__init__)
    assert [(p.name, p.default, p.kind) for p in fast_sig.parameters.values()] == [
        (p.name, p.default, p.kind) for p in slow_sig.parameters.values()
    ]
    with pytest.raises(dataclasses.FrozenInstanceError):
        _Fast(1).a = 2
    with pytest.raises(TypeError):
        _Fast()
    assert dataclasses.replace(_Fast(1), b=9.0) == _Fast(1, 9.0)


def test_fast_init_refuses_what_it_cannot_build():
    @dataclasses.dataclass(frozen=True)
    class Factory:
        a: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass
    class Mutable:
        a: int

    for cls in (Factory, Mutable):
        with pytest.raises(TypeError):
            fast_init(cls)


@pytest.mark.parametrize(
    "cls", [SwarmSnapshot, TargetState, SetpointBatch, TickRecord, ControlTerms, Reference, Limited]
)
def test_the_per_tick_values_use_it_with_their_dataclass_signature(cls):
    names = [f.name for f in dataclasses.fields(cls)]
    assert list(inspect.signature(cls.__init__).parameters)[1:] == names
    # fast_init's: no field set through object.__setattr__ (dataclasses' frozen __init__ does that)
    assert "__setattr__" not in cls.__init__.__code__.co_names
