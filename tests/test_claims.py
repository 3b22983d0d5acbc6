from helpers import claims


def test_record_and_collect_round_trip(tmp_path):
    claims.record("05", [("heads match", "0.4 vs 0.02", True), ("DUSt3R asymmetric", "no checkpoint", None)],
                  tmp_path, "organism", "ci")
    claims.record("04", [("transition in the middle", "layer 3", False)], tmp_path, "organism", "ci")
    records = claims.collect(tmp_path)
    assert [r["chapter"] for r in records] == ["04", "05"]
    assert [c["verdict"] for c in records[1]["claims"]] == ["reproduced", "not testable here"]
    assert records[0]["claims"][0]["verdict"] == "not reproduced"
    # re-running a chapter replaces its own records only
    claims.record("04", [("transition in the middle", "layer 2", True)], tmp_path, "organism", "ci")
    records = claims.collect(tmp_path)
    assert records[0]["claims"][0]["number"] == "layer 2" and len(records) == 2
    assert "[reproduced] heads match: 0.4 vs 0.02" in claims.format_table(records)
    assert not list(tmp_path.glob(".claims-*")), "no temporary files left behind"


def test_collect_of_a_missing_folder_is_empty(tmp_path):
    assert claims.collect(tmp_path / "nothing") == []
