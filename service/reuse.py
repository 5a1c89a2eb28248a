"""Reuse of validated request parts that come again and again, byte for byte.

A planning service conditions the same prior on goal after goal: every request carries
the same ProMP, and validating its nested lists (the covariance alone is ``M^2``
numbers) costs more than the conditioning. Validation is a pure function of the
value, so a :class:`ReuseCache` keeps the last validated models by the exact content of
their input: the :mod:`marshal` bytes of a value decoded from JSON (dicts, lists, str,
int, float, bool, None; every float by its bits, so ``NaN`` is never ``null`` and
``-0.0`` never ``0.0``). Equal bytes mean an equal value of the same types, so the
cached model is the one validation would build; the models are frozen with read-only
arrays, so sharing them is safe. Only successes are kept: an invalid value is
validated, and reported, every time.

Only JSON-decoded values may be keyed (the caller says so with the validation context
:data:`JSON_DECODED`): marshal writes any buffer (bytes, a numpy array of any dtype
and shape) as the same bytes, so arrays and bytes would alias.

A value is keyed only from its second appearance (a cheap fingerprint remembers the
first), so values that never come back, such as the posteriors a client receives,
cost a fingerprint and not a serialisation.
"""

from __future__ import annotations

import collections
import marshal
import threading
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

__all__ = ["JSON_DECODED", "MAX_KEY_BYTES", "ReuseCache", "json_decoded"]

_T = TypeVar("_T")
#: marshal format 2: floats as their 8 bytes, and no back-references (format 3 and later
#: flag objects by their reference count, so equal values could give unequal bytes).
_MARSHAL_VERSION = 2

#: Default largest key kept [bytes] (a ProMP of about 340 parameters).
MAX_KEY_BYTES = 1 << 20

#: The pydantic validation context of a request decoded from JSON (never modified).
JSON_DECODED: dict[str, Any] = {"promplan.json_decoded": True}


def json_decoded(context: Any) -> bool:
    """Whether a validation context is :data:`JSON_DECODED`'s (the value holds only
    JSON types). The service validates requests in pydantic's lax mode; a caller that
    adds ``strict=True`` must not pass this context (a model kept from a lax
    validation would be returned)."""
    return isinstance(context, dict) and context.get("promplan.json_decoded") is True


class ReuseCache(Generic[_T]):
    """Validated models by the exact content of their plain input (see the module).

    Parameters
    ----------
    fingerprint : callable
        A cheap summary of an input dict (a few of its values); equal inputs must have
        equal fingerprints. None, an exception or an unhashable value: the input is
        never reused (odd input, or one whose key would exceed ``max_key_bytes``).
        Only the fingerprint's hash is kept (never the input's values: a refused
        request leaves nothing behind).
    size : int
        Models kept (least recently used dropped first).
    max_key_bytes : int
        Inputs whose key is larger are not kept [bytes].
    """

    def __init__(self, fingerprint: Callable[[dict[str, Any]], Hashable | None], *,
                 size: int = 32, max_key_bytes: int = MAX_KEY_BYTES) -> None:
        self._fingerprint = fingerprint
        self._size = size
        self._max_key_bytes = max_key_bytes
        self._models: collections.OrderedDict[bytes, _T] = collections.OrderedDict()
        self._seen: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._lock = threading.Lock()

    def validate(self, value: Any, handler: Callable[[Any], _T]) -> _T:
        """``handler(value)``, or the model it built for an equal ``value`` before.

        ``value`` must hold only JSON types (see the module).
        """
        key = self._key(value)
        if key is None:
            return handler(value)
        with self._lock:
            model = self._models.get(key)
            if model is not None:
                self._models.move_to_end(key)
                return model
        model = handler(value)
        with self._lock:
            self._models[key] = model
            while len(self._models) > self._size:
                self._models.popitem(last=False)
        return model

    def _key(self, value: Any) -> bytes | None:
        """The content key of a plain dict seen before, else None (and remember it)."""
        if type(value) is not dict:
            return None
        try:
            fingerprint = self._fingerprint(value)
            mark = None if fingerprint is None else hash(fingerprint)
        except Exception:  # odd input: validation reports it
            return None
        if mark is None:
            return None
        with self._lock:
            if mark not in self._seen:
                self._seen[mark] = None
                while len(self._seen) > 8 * self._size:
                    self._seen.popitem(last=False)
                return None
            self._seen.move_to_end(mark)
        try:
            key = marshal.dumps(value, _MARSHAL_VERSION)
        except ValueError:  # not plain data (numpy arrays, subclasses): not reused
            return None
        return key if len(key) <= self._max_key_bytes else None

    def clear(self) -> None:
        """Forget every model and fingerprint."""
        with self._lock:
            self._models.clear()
            self._seen.clear()

    def __len__(self) -> int:
        return len(self._models)
