"""Pooled campaign modes take the names the sessions gave their modes by shape (issue 22, item
5 carried to campaigns): the pooled PSDs are one channel's, so no shape can be measured there."""

from processing.analysis import naming
from processing.analysis.modal import Mode
from processing.campaign.run import _name_pooled

SHAPE = "shape along the carbody (a at +0 m, b at +9.5 m; carbody 26.4 m): MAC ..."


def rows(pairs, how=SHAPE):
    return [{"session_id": f"s{i}", "name": n, "frequency_hz": f, "identified": True, "naming": how}
            for i, (n, f) in enumerate(pairs)]


def mode(name, band, f):
    return Mode(name, band, f, 0.02, None, None, True, None, "m", ("a",), "configured band", 30)


def test_pooled_candidates_take_the_sessions_shape_names_whatever_the_bands():
    sessions = rows([("bounce", 1.75), ("bending", 8.45), ("bounce", 1.77), ("bending", 8.40)])
    # bands swapped: the candidate found in the "bounce" band (6-12 Hz) is the bending
    modes = [mode("bounce", (6.0, 12.0), 8.43), mode("bending", (0.8, 2.5), 1.76)]
    _name_pooled(modes, sessions)
    assert [(m.name, m.identified) for m in modes] == [("bending", True), ("bounce", True)]
    assert all(m.naming.startswith("the sessions' shape naming (4 session(s)") for m in modes)


def test_a_pooled_candidate_near_no_shape_named_mode_is_not_named():
    sessions = rows([("bounce", 1.75), ("bounce", 1.76)])  # the sessions' bending-band candidates were not named
    modes = [mode("bounce", (0.8, 2.5), 1.755), mode("bending", (6.0, 12.0), 7.0)]  # 7.0 Hz: a line, say
    _name_pooled(modes, sessions)
    assert (modes[0].name, modes[0].identified) == ("bounce", True)
    assert (modes[1].name, modes[1].identified, modes[1].reason) == ("unnamed", False, "shape_unmatched")


def test_sessions_named_by_band_leave_the_bands_to_decide():
    sessions = rows([("bounce", 1.75), ("bending", 8.45)], how="configured band (one vertical channel)")
    assert naming.name_pooled([8.45, 1.75], sessions) is None
    modes = [mode("bounce", (6.0, 12.0), 8.45), mode("bending", (0.8, 2.5), 1.75)]
    _name_pooled(modes, sessions)
    assert [m.name for m in modes] == ["bounce", "bending"] and modes[0].naming == "configured band"


def test_two_candidates_on_one_name_the_nearer_keeps_it():
    names, _ = naming.name_pooled([1.74, 1.80, None], rows([("bounce", 1.75)]))
    assert names == ["bounce", None, None]
