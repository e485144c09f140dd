"""What starts and watches processes (the operator's tools): launcher, up, soak, health, router,
certificates. No service imports this floor."""
