"""The magcal services: the command line (cli) and the HTTP API (app, server)."""
