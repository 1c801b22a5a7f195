"""Bearer tokens on a real server: header or ?token=, write implies read, 401 and 403."""

from __future__ import annotations

import time

from centre_support import ThreadedCentre, centre_settings

READ = "read-token-0123"
WRITE = "write-token-4567"


def test_tokens_guard_reads_and_writes(database_url: str) -> None:
    settings = centre_settings(database_url, read_tokens=[READ], write_tokens=[WRITE])
    with ThreadedCentre(settings) as centre:
        with centre.client() as anonymous:
            missing = anonymous.get("/v1/roads")
            assert missing.status_code == 401
            assert missing.headers["www-authenticate"] == "Bearer"
            assert missing.json() == {"detail": "an API token is required"}
            assert anonymous.get("/v1/health").status_code == 401
            assert anonymous.post("/v1/roads", json={"id": "r1"}).status_code == 401
            assert anonymous.get("/v1/roads", params={"token": READ}).status_code == 200
            assert anonymous.get("/v1/roads", params={"token": "wrong-token"}).status_code == 401
            # The header wins over the query string.
            both = anonymous.get(
                "/v1/roads", params={"token": READ}, headers={"Authorization": "Bearer nope-nope"}
            )
            assert both.status_code == 401
        with centre.client("not-a-token") as stranger:
            invalid = stranger.get("/v1/roads")
            assert invalid.status_code == 401
            assert invalid.json() == {"detail": "a valid API token is required"}
        with centre.client(READ) as reader:
            assert reader.get("/v1/roads").status_code == 200
            assert reader.get("/v1/health").status_code == 200
            refused = reader.post("/v1/roads", json={"id": "r1"})
            assert refused.status_code == 403
            assert refused.json() == {"detail": "this token may only read"}
            batch = {"v": 1, "ap_id": "L-0", "boot": 1, "seq": 0, "sent_at": time.time(), "obs": []}
            assert reader.post("/v1/observations", json=batch).status_code == 403
        with centre.client(WRITE) as writer:
            assert writer.post("/v1/roads", json={"id": "r1"}).status_code == 201
            assert writer.get("/v1/roads/r1").status_code == 200  # a write token reads too
            assert writer.delete("/v1/roads/r1").status_code == 204
        with centre.client() as anonymous:
            by_query = anonymous.post("/v1/roads", params={"token": WRITE}, json={"id": "r2"})
            assert by_query.status_code == 201


def test_write_tokens_only_leave_reads_open(database_url: str) -> None:
    settings = centre_settings(database_url, write_tokens=[WRITE])
    with ThreadedCentre(settings) as centre, centre.client() as anonymous:
        assert anonymous.get("/v1/roads").status_code == 200
        assert anonymous.post("/v1/roads", json={"id": "r1"}).status_code == 401
        assert (
            anonymous.post(
                "/v1/roads", json={"id": "r1"}, headers={"Authorization": f"Bearer {WRITE}"}
            ).status_code
            == 201
        )
