"""An enumeration whose members carry a message: `(value, message)` per member.

For result codes that a report prints with what they mean (the decisions of
`renderer.statistics.errors`, a selection's status):

```python
class Decision(MessageEnum):
    good = "good", "the upper confidence bound is within the tolerance"

Decision("good").message   # the message; str(Decision.good) == "good"
```
"""

from __future__ import annotations

import enum


class MessageEnum(enum.Enum):
    """A member is `name = value, message`; its `value` is the first, `message` the second,
    and `str(member)` its value."""

    def __new__(cls, value, message: str):
        member = object.__new__(cls)
        member._value_ = value
        member.message = message
        return member

    def __str__(self) -> str:
        return str(self.value)
