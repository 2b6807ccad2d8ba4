"""Security of the bus: certificates (``certs``), identities, the router ACL (``acl``)."""
