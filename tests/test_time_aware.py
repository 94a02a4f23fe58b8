"""The still's time-aware compositing (issue 21): a keyframe person is shown over sculpture of
their own moment; elsewhere depth decides. Small synthetic bodies, rendered at 320x180."""
import numpy as np
import pytest

from mosculp.render.composite import (front_mrf, gap_px, give_way, own_moment, own_spans, own_tolerance, part_motion,
                                      person_gaps, teeth_px, tied, time_aware_front)

W, H = 320, 180


def test_own_spans_end_where_the_motion_crosses_the_tolerance():
    m = np.array([[0.30, 0.0], [0.10, 0.0], [0.0, 0.0], [0.05, 0.2], [0.20, 0.4]], np.float32)   # (T=5, P=2)
    s = own_spans(m, 2, np.array([0.15, 0.1], np.float32))
    assert s[0, 0] == pytest.approx(0.75) and s[0, 1] == pytest.approx(3 + 0.1 / 0.15)
    assert s[1, 0] == pytest.approx(0.0) and s[1, 1] == pytest.approx(2.5)


def test_own_moment_looks_up_the_persons_span_for_the_samples_part():
    spans = np.array([[[0, 4], [0, 1]], [[8, 12], [9, 11]]], np.float32)            # (K=2, P=2, 2)
    person_k = np.array([[0, 0, 1, 1, -1]])
    tags = np.array([[[3, 0], [3, 1], [10, 1], [13, 0], [3, 0]]], np.float32)
    assert own_moment(person_k, tags, spans).tolist() == [[True, False, True, False, False]]
    tags[0, 0] = np.nan                                                                # no sample: depth decides
    assert not own_moment(person_k, tags, spans)[0, 0]


@pytest.fixture(scope="module")
def carried(body):
    """A whole-body sculpture of the mean body carried 2 m sideways over 31 frames, seen from
    4 m at 320x180 px, and four keyframe people in it (frames 0, 10, 20, 30): dict of the
    sculpture's depth, its samples' tags, the people's depth and index, their own spans per
    part, and per keyframe the depth of the samples outside that person's own moment."""
    from mosculp.render.gl import MAX_PARTS, NearestTags, Renderer
    from mosculp.render.scene import part_of_vertex
    from mosculp.sculpture.parts import PartSet
    from mosculp.sculpture.sweep import densify, world_vertices
    from mosculp.testing.bodies import carried_fit
    fit = carried_fit(T=31, metres=2.0)
    fit.translation[:, 0] -= 1.0                                                    # centred in the view
    whole = PartSet.from_body(body).part("all")
    part_v = part_of_vertex(whole.faces, whole.part_id, len(whole.vertices) + len(whole.loops))
    K, wfc = fit.camera.K.copy(), fit.world_from_camera
    K[:2] *= W / fit.camera.width
    sw = densify(fit, body, whole.vertices, 0, 30, 0.02)
    lookup = np.full(int(whole.vertices.max()) + 1, -1)
    lookup[sw.index] = np.arange(len(sw.index))
    S = whole.close(sw.vertices[:, lookup[whole.vertices]])                         # (S, n, 3)
    n = S.shape[1]
    faces = (whole.faces[None] + n * np.arange(len(S))[:, None, None]).reshape(-1, 3)
    s_time, s_part = np.repeat(sw.times, n), np.tile(part_v, len(S))
    r = Renderer(W, H, "cpu")
    tagger = NearestTags(W, H, r.ctx)
    tagger.begin(K, wfc)
    tagger.draw(S.reshape(-1, 3), faces, np.stack([s_time, s_part], 1))
    out = {"s_depth": r.depth_map(K, wfc, S.reshape(-1, 3), faces), "tags": tagger.read()}
    V = whole.close(world_vertices(fit, body, fit.pose, fit.translation, whole.vertices))     # (31, n, 3)
    ts = [0, 10, 20, 30]
    out["person_d"] = np.full((H, W), np.inf, np.float32)
    out["person_k"] = np.full((H, W), -1)
    for k, t in enumerate(ts):
        d = r.depth_map(K, wfc, V[t], whole.faces)
        near = d < out["person_d"]
        out["person_d"][near], out["person_k"][near] = d[near], k
    tol = own_tolerance(V[0], part_v, MAX_PARTS, 0.02)
    out["spans"] = spans = np.stack([own_spans(part_motion(V, V[t], part_v, MAX_PARTS), t, tol) for t in ts])
    last = faces[:, 2]                                          # (a face takes its last vertex's tags)
    out["other_d"] = [r.depth_map(K, wfc, S.reshape(-1, 3), faces[(s_time[last] < spans[k, s_part[last], 0])
                                                                  | (s_time[last] > spans[k, s_part[last], 1])])
                      for k in range(len(ts))]
    r.release()
    return out


def test_a_whole_body_sculpture_shows_its_keyframe_people(carried):
    """Where nothing but the person's own moment is over them (no sample from outside their
    span nearer by 3 cm), the time-aware still shows >= 80% of each keyframe person; depth
    alone shows none of them."""
    c = carried
    own = own_moment(c["person_k"], c["tags"], c["spans"])
    front = time_aware_front(c["s_depth"], c["person_d"], own)
    depth_only = front_mrf(c["s_depth"], c["person_d"])
    for k in range(4):
        person = c["person_k"] == k
        free = person & ~(c["other_d"][k] < c["person_d"] - 0.03)
        assert free.sum() > 0.6 * person.sum() > 1000
        assert (free & ~front).sum() / free.sum() >= 0.8
        assert (free & ~depth_only).sum() / free.sum() < 0.05


def test_tied_is_sculpture_within_its_parts_tolerance_in_front():
    """The still's and the growing video's tie: the sculpture no more than its sample's part tolerance nearer."""
    person = np.array([[4.0, 4.0, 4.0, 4.0, np.inf, 4.0]], np.float32)
    sculpture = np.array([[3.95, 3.85, 4.2, 3.95, 3.0, np.inf]], np.float32)
    tags = np.array([[[1, 0], [1, 0], [1, 1], [1, 1], [1, 0], [1, 0]]], np.float32)
    tol = np.array([0.1, 0.02], np.float32)
    assert tied(person, sculpture, tags, tol).tolist() == [[True, False, True, False, False, False]]
    tags[0, 0, 1] = np.nan                                          # no sample there: depth decides
    assert not tied(person, sculpture, tags, tol)[0, 0]


@pytest.mark.parametrize("back,least,most", [(0.04, 0.8, 1.0), (0.5, 0.0, 0.1)])
def test_growing_video_shows_a_person_just_behind_their_earlier_body(body, back, most, least):
    """The growing video's current person, ``back`` m farther than their own body of 20 frames
    before (the whole-body sculpture of it, still), seen from 4 m: 4 cm is within the parts'
    tolerances (a monocular fit's depth from frame to frame is no better): the person shows
    (>= 80% of their pixels under the sculpture); half a metre behind, the earlier body hides them
    (depth decides, <= 10%)."""
    from mosculp.render.gl import MAX_PARTS, NearestTags, Renderer
    from mosculp.render.scene import part_of_vertex
    from mosculp.sculpture.parts import PartSet
    from mosculp.sculpture.sweep import world_vertices
    from mosculp.testing.bodies import carried_fit
    fit = carried_fit(T=2, metres=0.0)
    fit.translation[1, 2] += back
    whole = PartSet.from_body(body).part("all")
    part_v = part_of_vertex(whole.faces, whole.part_id, len(whole.vertices) + len(whole.loops))
    K, wfc = fit.camera.K.copy(), fit.world_from_camera
    K[:2] *= W / fit.camera.width
    V = whole.close(world_vertices(fit, body, fit.pose, fit.translation, whole.vertices))     # (2, n, 3)
    r = Renderer(W, H, "cpu")
    tagger = NearestTags(W, H, r.ctx)
    tagger.begin(K, wfc)
    tagger.draw(V[0], whole.faces, np.stack([np.zeros(len(part_v)), part_v], 1))
    s_depth, tags = r.depth_map(K, wfc, V[0], whole.faces), tagger.read()
    person_d = r.depth_map(K, wfc, V[1], whole.faces)
    r.release()
    tol = own_tolerance(V[0], part_v, MAX_PARTS, 0.02)
    front = time_aware_front(s_depth, person_d, tied(person_d, s_depth, tags, tol))
    under = np.isfinite(person_d) & np.isfinite(s_depth)             # the person where the sculpture is too
    shown = float((under & ~front).sum() / under.sum())
    print(f"{back} m behind: {shown:.2f} of the person under the sculpture shown")
    assert under.sum() > 1000 and least <= shown <= most


def test_a_sweeps_teeth_give_way_to_the_person_at_the_edge_of_their_own_moment():
    """A band of sculpture 30 px wide with a comb of 4 px teeth hanging from it over a person
    whose own moment is just below the teeth on the left: those teeth give way (13 px at
    1280x720); the band, the teeth off the person and the teeth far from the own moment stay."""
    assert teeth_px(1280, 720) == 13 and teeth_px(320, 180) == 3
    front = np.zeros((100, 300), bool)
    front[10:40] = True                                             # the band
    for x in range(0, 300, 8):
        front[40:55, x:x + 4] = True                                # the teeth
    person = np.zeros_like(front)
    person[:, :200] = True
    own = np.zeros_like(front)
    own[56:70, :90] = True                                          # the person's own moment, left
    gone = give_way(front, person, own, 13)
    out = front & ~gone
    assert not out[43:55, :88].any()                                # teeth there: gone (but their
    assert out[40:55, :88].sum() < 0.25 * front[40:55, :88].sum()   # roots, where the disk fits)
    assert (out[40:55, 110:] == front[40:55, 110:]).all()           # far from it, or off the person: kept
    assert out[12:38].all()                                         # the band: kept
    assert not give_way(front, person, own, 1).any() and not give_way(front, person, own & False, 13).any()


def test_sculpture_in_narrow_gaps_between_a_persons_slivers_goes_to_the_person():
    """A hand over its own sweep: the person shown in 6 px slivers with 10 px of sculpture between
    them (the ribs of the moments beside its own) reads as a comb; the gaps go to the person
    (33 px at 1280x720). A band of sculpture 40 px wide across the person, a 10 px ribbon with
    the person on one side only, and sculpture off the person stay in front."""
    assert gap_px(1280, 720) == 33
    overlap = np.zeros((200, 300), bool)
    overlap[:, :200] = True                                         # the person over the sculpture
    front = np.ones_like(overlap)
    for x in range(0, 80, 16):
        front[20:80, x:x + 6] = False                               # the slivers shown
    front[120:160, :] = True                                        # the band
    front[100:110, 100:] = True                                     # the ribbon ...
    front[110:120, 100:] = False                                    # ... the person below it only
    front[90:100, 100:] = True
    gaps = person_gaps(front, overlap, 33)
    out = front & ~gaps
    assert not out[25:75, 0:70].any()                               # the comb: the person whole
    assert out[120:160].all() and out[100:110, 100:].all()          # the band and the ribbon kept
    assert (out[:, 200:] == front[:, 200:]).all()                   # off the person: kept
    assert not person_gaps(front, overlap, 1).any() and not person_gaps(front, overlap & False, 33).any()
    assert not (gaps & ~front).any()                                # only sculpture pixels change
