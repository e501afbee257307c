"""One repository per resource of the store (issue 14 item 6), sharing the store's Catalog:
``versions`` (:mod:`storage.repositories.versions`); trials, runs, drift checks and tokens follow."""
