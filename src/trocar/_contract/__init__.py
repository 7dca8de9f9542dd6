"""The component contract's types: port records and the leaf-system base class.

They sit below every layer (beside the validators and the errors) so that the pure layers
(``control``, ``perception``, ``calibration``) can implement the contract without importing
:mod:`trocar.system`, which wires and runs components (diagrams, executors, sinks) and sits
above them. Users import these names from :mod:`trocar.system`, which re-exports them.
"""

from trocar._contract._leaf import EVENT, ON_NAN, ON_STALE, GeneratorSnapshot, LeafSystem, check_rate
from trocar._contract._records import (
    NAN3,
    Record,
    all_finite,
    check_finite,
    finite3,
    freeze_array,
    is_contract_record,
    is_record_type,
    record_fields,
    records_equal,
    type_fits,
)

__all__ = [
    "Record",
    "all_finite",
    "check_finite",
    "freeze_array",
    "finite3",
    "NAN3",
    "is_contract_record",
    "is_record_type",
    "record_fields",
    "records_equal",
    "type_fits",
    "LeafSystem",
    "EVENT",
    "ON_NAN",
    "ON_STALE",
    "GeneratorSnapshot",
    "check_rate",
]
