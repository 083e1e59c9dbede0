"""Camera adapters behind runtime.contracts.devices.Camera. SDK-backed ones import their SDK lazily."""
