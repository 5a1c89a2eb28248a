"""promplan.service: the Zenoh-exposed planning service."""
