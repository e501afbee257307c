"""``magcal store check`` and ``magcal store repair``: catalog against files, and a rebuilt catalog.

``check`` prints every disagreement between the catalog and the files (one line each: code,
path, what) and exits 1 when there is any, 0 when they agree; a file an earlier check found in
agreement and unchanged since is not read again unless ``--full`` (:mod:`storage.check_cache`). ``repair`` rebuilds a lost or
damaged catalog from the trial files, version records, audit files, published documents and the
token snapshot (plus whatever a readable old catalog still holds), moves the old catalog aside,
and prints what it restored and what it could not. Neither opens the store the usual way
(which refuses a missing catalog); see :mod:`storage.repair`.

May import: storage, services.keyring, config.settings, the standard library.
"""

from __future__ import annotations

from config.settings import get_settings
from services.keyring import check_keys
from storage.repair import check_store, repair_store

EXIT_OK, EXIT_DISAGREES = 0, 1


def cmd_store(args, out) -> int:
    if args.store_command == "check":
        report = check_store(args.home_path, full=args.full)
        if report.signing_keys is not None:
            # the key files are checked only when the catalog could be read
            for code, path, detail in check_keys(report.home, report.signing_keys, get_settings()):
                report.add(code, path, detail)
        checked = ", ".join(f"{n} {what}" for what, n in report.checked.items())
        text = [f.line() for f in report.findings]
        text.append(f"store {report.home}: " + ("catalog and files agree" if report.ok else
                                                  f"{len(report.findings)} disagreement(s)") + f" ({checked})")
        out.result(report.to_dict(), "\n".join(text))
        return EXIT_OK if report.ok else EXIT_DISAGREES
    report = repair_store(args.home_path)
    out.result(report.to_dict(), "\n".join(report.lines()))
    return EXIT_OK


__all__ = ["cmd_store"]
