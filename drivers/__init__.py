"""Device drivers: codec + transport + lifecycle, one subpackage per device."""
