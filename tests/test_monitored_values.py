"""The gateway's monitored items keep the value written, not a deep copy of it
(runtime.gateway.served.share_monitored_values): pinned against the asyncua it replaces."""

from __future__ import annotations

import inspect

import pytest
from asyncua import ua
from asyncua.server.monitored_item_service import MonitoredItemValues

from runtime.gateway import served


def test_what_it_replaces_is_asyncuas_deep_copy() -> None:
    # If asyncua's method changes, the replacement must be looked at again.
    lines = [ln.strip() for ln in inspect.getsource(served.ASYNCUA_SET_CURRENT).splitlines()]
    code = [ln for ln in lines if ln and not ln.startswith(("#", "def "))]
    assert code == ["self.old_dvalue = self.current_dvalue", "self.current_dvalue = copy.deepcopy(cur_val)"]


def test_the_last_two_values_are_kept_as_written(monkeypatch: pytest.MonkeyPatch) -> None:
    # The patch is process-wide: undone after the test, so the other tests run asyncua as shipped.
    original = MonitoredItemValues.set_current_datavalue
    monkeypatch.setattr(MonitoredItemValues, "set_current_datavalue", original)
    served.share_monitored_values()
    values = MonitoredItemValues()
    first = ua.DataValue(ua.Variant(1.0, ua.VariantType.Double))
    second = ua.DataValue(ua.Variant(2.0, ua.VariantType.Double))
    values.set_current_datavalue(first)
    values.set_current_datavalue(second)
    assert values.get_old_datavalue() is first
    assert values.get_current_datavalue() is second
