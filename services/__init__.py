"""The magcal services: the HTTP API (app, server, services.api: one router per resource), its
auth, signing and signing keys; and the command line (services.cli), which the API never imports.
"""
