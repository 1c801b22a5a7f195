"""The REST adapter: routes under ``/v1``, their bodies, bearer-token auth, error mapping."""
