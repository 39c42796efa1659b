"""Who may do what on the bus: per-run logins, access-control rules and the TLS PKI."""
