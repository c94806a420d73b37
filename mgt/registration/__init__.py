"""`mgt register`: fit the template topology to a clothed scan (clean, body fit, non-rigid registration, report)."""
