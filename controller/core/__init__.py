"""The controller core: `Controller.step(readings, now) -> Command`, pure of I/O, and the one
configuration (`ControllerConfig`) that every default comes from."""
