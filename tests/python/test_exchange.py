"""The exchange from Python: a DeltaSender tapping one robot's Integrator, a DeltaReceiver applying its
packets into a teammate's map over a LossyChannel (docs/exchange.md, docs/exchange-protocol.md).

The truth is the sender's own map, built from the exact factors the packets quantise: the teammate's
map must agree with it to the codec's precision, hold no voxel the sender's does not, and never count
a packet twice, whatever the link repeats or an attacker forges."""
import threading

import numpy as np
import pytest

import crmap

KEY = crmap.team_key_from_passphrase("test team")
LIDAR = crmap.LidarModel(sigma_m=0.03, max_range_m=10.0)
VOXEL = 0.1


def wall_scan(step):
    """A 60 × 30 fan of returns from a wall 4 m ahead, noisy in depth; a different draw per step."""
    rng = np.random.default_rng(step)
    y, z = np.meshgrid(np.linspace(-2.0, 2.0, 60), np.linspace(-1.0, 1.0, 30))
    x = 4.0 + rng.normal(0.0, 0.02, y.size)
    return np.stack([x, y.ravel(), z.ravel()], axis=1), np.zeros(3)


def robot(origin=1, **sender_options):
    m = crmap.Map(voxel_size_m=VOXEL)
    integ = crmap.Integrator(m)
    return m, integ, crmap.DeltaSender(integ, KEY, origin=origin, **sender_options)


def teammate(team=(1,), own_origin=2, voxel_size_m=VOXEL, key=KEY):
    m = crmap.Map(voxel_size_m=voxel_size_m)
    integ = crmap.Integrator(m)
    return m, integ, crmap.DeltaReceiver(integ, key, own_origin=own_origin, team=list(team))


def by_voxel(m):
    v = m.voxels()
    return {tuple(k): (mean, sd) for k, mean, sd in zip(v["index"], v["mean"], v["std"])}


def packets_of_scans(n_scans, **sender_options):
    """The sender's map and the packets of n_scans wall scans, polled after each scan."""
    m, integ, sender = robot(**sender_options)
    packets = []
    for t in range(n_scans):
        integ.integrate_points(*wall_scan(t), LIDAR)
        packets += sender.poll(now_s=float(t))
    return m, sender, packets


def test_a_teammate_map_agrees_with_the_senders_to_the_codecs_precision():
    a, sender, packets = packets_of_scans(5)
    assert sender.stats["factors_added"] > 0 and sender.pending_factors == 0
    assert all(isinstance(p, bytes) and len(p) <= 250 for p in packets)
    b, _, receiver = teammate()
    assert [receiver.receive(p) for p in packets] == ["applied"] * len(packets)
    stats = receiver.apply()
    assert stats.voxel_updates == receiver.stats["factors_applied"] == sender.stats["factors_sent"]

    va, vb = by_voxel(a), by_voxel(b)
    assert set(vb) <= set(va)  # nothing the sender did not see
    assert len(vb) > 0.7 * len(va)  # voxels whose every factor codes to "no change" are not sent
    prior = (b.prior_mean, b.prior_std)
    d_mean = max(abs(va[k][0] - vb.get(k, prior)[0]) for k in va)
    d_std = max(abs(va[k][1] - vb.get(k, prior)[1]) for k in va)
    # 8-bit codes with error feedback: each voxel's codes stay within half a code step of log
    # likelihood ratio of its factors, across polls; measured here: max |Δ mean| 0.0028 and |Δ std|
    # 0.0018 over five polls (0.0073 in mean when each poll forgets the rounding: max_owed_voxels=0).
    # 0.005 lies between the two, far below the 0.4 a voxel moves.
    assert d_mean < 0.005 and d_std < 0.005
    assert max(abs(v[0] - a.prior_mean) for v in va.values()) > 0.4


def test_repeats_duplicates_and_reordering_apply_each_packet_once():
    a, _, packets = packets_of_scans(3)
    clean, _, r0 = teammate()
    for p in packets:
        r0.receive(p)
    r0.apply()

    lossy, _, receiver = teammate()
    link = crmap.LossyChannel(repeats=3, duplicate=0.5, max_delay_s=2.0, seed=7)
    for t, p in enumerate(packets):
        link.send(p, now_s=0.01 * t)
    arrived = link.receive(now_s=10.0)
    assert link.pending == 0 and len(arrived) == link.stats["delivered"] > 3 * len(packets)
    statuses = [receiver.receive(p) for p in arrived]
    assert statuses.count("applied") == len(packets)
    assert statuses.count("duplicate") == len(arrived) - len(packets)
    receiver.apply()
    # Staged in another order with copies, applied in one call: the same beliefs bit for bit.
    vc, vl = clean.voxels(), lossy.voxels()
    assert np.array_equal(vc["index"], vl["index"]) and np.array_equal(vc["mean"], vl["mean"])
    assert np.array_equal(vc["std"], vl["std"])


def test_a_seeded_channel_replays_the_same_faults():
    _, _, packets = packets_of_scans(1)

    def run():
        link = crmap.LossyChannel(loss=0.4, burst_enter=0.05, burst_exit=0.5, max_delay_s=0.5, seed=11)
        for t, p in enumerate(packets):
            link.send(p, now_s=0.01 * t)
        return link.receive(now_s=5.0), link.stats

    (first, s1), (second, s2) = run(), run()
    assert first == second and s1 == s2
    assert 0 < s1["lost"] < s1["copies"] and s1["delivered"] == len(first)


def test_forged_corrupted_and_foreign_packets_change_nothing():
    _, _, packets = packets_of_scans(1)
    p = packets[0]
    b, _, receiver = teammate()
    corrupted = bytearray(p)
    corrupted[len(p) // 2] ^= 0x10
    assert receiver.receive(bytes(corrupted)) == "bad tag"
    assert receiver.receive(p[:3]) == "bad tag"
    assert receiver.receive(b"") == "bad tag"
    _, _, other_key = teammate(key=crmap.team_key_from_passphrase("another team"))
    assert other_key.receive(p) == "bad tag"
    _, _, outsider = teammate(team=(3,))
    assert outsider.receive(p) == "unknown origin"
    _, _, itself = teammate(team=(1,), own_origin=1)
    assert itself.receive(p) == "own origin"
    _, _, coarse = teammate(voxel_size_m=0.2)
    assert coarse.receive(p) == "wrong resolution"
    receiver.apply()
    assert b.num_voxels == 0
    assert receiver.stats["bad_tag"] == 3 and receiver.stats["applied"] == 0
    # A memoryview and a NumPy byte array are packets too; other buffers are refused.
    assert receiver.receive(memoryview(p)) == "applied"
    assert receiver.receive(np.frombuffer(p, dtype=np.uint8)) == "duplicate"
    with pytest.raises(TypeError):
        receiver.receive(np.zeros(4, dtype=np.float32))


def test_a_restarted_receiver_with_its_saved_state_applies_nothing_twice():
    _, _, packets = packets_of_scans(2)
    b, _, receiver = teammate()
    half = len(packets) // 2
    for p in packets[:half]:
        receiver.receive(p)
    receiver.apply()
    state = receiver.save_state()
    before = by_voxel(b)

    # The robot restarts: its map comes back from disk (here: the same map), the receiver from its state.
    integ = crmap.Integrator(b)
    restarted = crmap.DeltaReceiver(integ, KEY, own_origin=2, team=[1])
    restarted.restore_state(state)
    assert {restarted.receive(p) for p in packets[:half]} == {"duplicate"}
    restarted.apply()
    assert by_voxel(b) == before
    with pytest.raises(crmap.FormatError):
        restarted.restore_state(state[:-1])
    with pytest.raises(crmap.ConfigError, match="window"):
        crmap.DeltaReceiver(integ, KEY, own_origin=2, team=[1], window=8192).restore_state(state)
    assert {restarted.receive(p) for p in packets[half:]} == {"applied"}
    with pytest.raises(crmap.ConfigError, match="staged"):
        restarted.restore_state(state)


def test_one_sender_per_integrator_and_a_dropped_sender_detaches():
    m = crmap.Map(voxel_size_m=0.25)  # not SenderOptions' default voxel size
    assert crmap._crmap._cpp_defaults()["SenderOptions"]["voxel_size_m"] != 0.25
    integ = crmap.Integrator(m)
    sender = crmap.DeltaSender(integ, KEY, origin=1)
    with pytest.raises(crmap.ConfigError, match="already feeds"):
        crmap.DeltaSender(integ, KEY, origin=2)
    assert sender.voxel_size_m == 0.25 and sender.origin == 1  # the map's voxel size, not the default
    del sender
    second = crmap.DeltaSender(integ, KEY, origin=2)
    integ.integrate_points(*wall_scan(0), LIDAR)
    assert second.stats["factors_added"] > 0
    # A map's own integrate_* calls use an integrator of their own, which feeds no sender.
    added = second.stats["factors_added"]
    m.integrate_points(*wall_scan(1), LIDAR)
    assert second.stats["factors_added"] == added


def test_bad_keys_and_options_are_refused():
    integ = crmap.Integrator(crmap.Map(voxel_size_m=VOXEL))
    with pytest.raises(ValueError, match="32 bytes"):
        crmap.DeltaSender(integ, b"short", origin=1)
    with pytest.raises(crmap.ConfigError, match="payload_bytes"):
        crmap.DeltaSender(integ, KEY, origin=1, payload_bytes=20)
    with pytest.raises(crmap.ConfigError):
        crmap.DeltaSender(integ, KEY, origin=1, code_bits=3)
    with pytest.raises(TypeError):
        crmap.DeltaSender(integ, KEY)
    with pytest.raises(crmap.ConfigError):
        crmap.DeltaReceiver(integ, KEY, own_origin=2, team=[1], window=100)
    with pytest.raises(crmap.ConfigError, match="team"):
        crmap.DeltaReceiver(integ, KEY, own_origin=2, team=[])
    crmap.DeltaReceiver(integ, KEY, own_origin=2, team=[1, 2])  # one list for the whole team
    with pytest.raises(TypeError):  # whose packets are whose is the caller's to say
        crmap.DeltaReceiver(integ, KEY)
    with pytest.raises(crmap.ConfigError):
        crmap.LossyChannel(loss=1.5)
    # A refused sender attached nothing: a valid one can still be made.
    crmap.DeltaSender(integ, KEY, origin=1)


def test_a_dense_frame_beyond_the_staging_cap_arrives_whole_through_receive_and_apply():
    a, sender, packets = packets_of_scans(3)
    factors = sender.stats["factors_sent"]
    # A cap far below the frames' evidence, as one dense depth frame exceeds the default cap.
    small = dict(max_staged_factors=20000)
    b1 = crmap.Map(voxel_size_m=VOXEL)
    i1 = crmap.Integrator(b1)
    plain = crmap.DeltaReceiver(i1, KEY, own_origin=2, team=[1], **small)
    statuses = [plain.receive(p) for p in packets]
    plain.apply()
    assert statuses.count("overloaded") > 0 and plain.stats["factors_applied"] < factors
    b2 = crmap.Map(voxel_size_m=VOXEL)
    i2 = crmap.Integrator(b2)
    whole = crmap.DeltaReceiver(i2, KEY, own_origin=2, team=[1], **small)
    report = whole.receive_and_apply(packets)
    assert report["packets"] == report["accepted"] == len(packets) and report["refused"] == 0
    assert whole.stats["factors_applied"] == factors == report["integration"].voxel_updates
    # Applied in several calls, its voxels still agree with the sender's to the codec's precision.
    va, vb = by_voxel(a), by_voxel(b2)
    assert set(vb) <= set(va)
    assert max(abs(va[k][0] - vb.get(k, (b2.prior_mean, 0))[0]) for k in va) < 0.02


def test_times_that_are_not_finite_are_refused():
    _, integ, sender = robot()
    link = crmap.LossyChannel()
    for bad in (float("nan"), float("inf")):
        with pytest.raises(crmap.ConfigError, match="now_s"):
            sender.poll(now_s=bad)
        with pytest.raises(crmap.ConfigError, match="now_s"):
            link.send(b"x", now_s=bad)
        with pytest.raises(crmap.ConfigError, match="now_s"):
            link.receive(now_s=bad)
    with pytest.raises(crmap.ConfigError, match="clock_s"):
        sender.clock_s = float("nan")  # factors are added at clock_s
    assert sender.clock_s == 0.0  # a refused poll or clock left it
    integ.integrate_points(*wall_scan(0), LIDAR)
    assert sender.stats["factors_added"] > 0
    assert link.stats["sent"] == 0


def test_polling_while_another_thread_integrates_loses_no_factor():
    m, integ, sender = robot()
    b, _, receiver = teammate()
    scans = 6
    done = threading.Event()
    packets = []
    updates = []

    def integrate():
        for t in range(scans):
            updates.append(integ.integrate_points(*wall_scan(t), LIDAR).voxel_updates)
        done.set()

    worker = threading.Thread(target=integrate)
    worker.start()
    while not done.is_set():
        packets += sender.poll(now_s=0.0)
    worker.join()
    packets += sender.poll(now_s=1.0)
    assert sender.stats["factors_added"] == sum(updates)
    assert sender.pending_factors == 0
    for p in packets:
        assert receiver.receive(p) == "applied"
        receiver.apply()
    assert receiver.stats["factors_applied"] == sender.stats["factors_sent"] > 0
