use super::*;

const GCS: Peer = Peer {
    system: 255,
    component: 190,
};
const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;

fn count(n: u16, t: MavMissionType) -> MavMessage {
    MavMessage::MISSION_COUNT(proto::dialect::MISSION_COUNT_DATA {
        count: n,
        target_system: 2,
        target_component: 1,
        mission_type: t,
        opaque_id: 0,
    })
}

/// Vertex `seq` of a polygon of `n` vertices at `(north, east)` [m] about home.
fn vertex(seq: u16, n: f32, ne: [f64; 2]) -> MISSION_ITEM_INT_DATA {
    let (lat, lon) = Home::SITL.to_geodetic(ne[0], ne[1]);
    MISSION_ITEM_INT_DATA {
        param1: n,
        x: (lat * 1e7).round() as i32,
        y: (lon * 1e7).round() as i32,
        seq,
        command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        target_system: 2,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        autocontinue: 1,
        mission_type: FENCE,
        ..MISSION_ITEM_INT_DATA::default()
    }
}

const SQUARE: [[f64; 2]; 4] = [[-10.0, -10.0], [-10.0, 10.0], [10.0, 10.0], [10.0, -10.0]];

fn square() -> Vec<MISSION_ITEM_INT_DATA> {
    (0..4).map(|i| vertex(i as u16, 4.0, SQUARE[i])).collect()
}

/// What it sent: requests' seq, or the ack's result.
#[derive(Debug, PartialEq)]
enum Out {
    Request(u16),
    Ack(MavMissionResult),
}

fn out(f: &mut StockFence) -> Vec<Out> {
    f.take_out()
        .into_iter()
        .map(|m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => {
                assert_eq!((r.target_system, r.target_component), (255, 190));
                Out::Request(r.seq)
            }
            MavMessage::MISSION_ACK(a) => {
                assert_eq!((a.target_system, a.target_component), (255, 190));
                Out::Ack(a.mavtype)
            }
            other => panic!("{other:?}"),
        })
        .collect()
}

fn item(i: MISSION_ITEM_INT_DATA) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(i)
}

/// Uploads `items` (count, then each item as asked) until it is acknowledged; the last
/// answer.
fn upload(f: &mut StockFence, items: &[MISSION_ITEM_INT_DATA]) -> Vec<Out> {
    let home = Home::SITL;
    f.on_message(0.0, GCS, &count(items.len() as u16, FENCE), &home);
    let mut last = out(f);
    for i in items {
        f.on_message(0.1, GCS, &item(i.clone()), &home);
        last = out(f);
        if matches!(last.last(), Some(Out::Ack(_))) {
            break;
        }
    }
    last
}

#[test]
fn a_polygon_is_asked_for_item_by_item_checked_and_stored() {
    let mut f = StockFence::new();
    let home = Home::SITL;
    f.on_message(0.0, GCS, &count(4, FENCE), &home);
    assert_eq!(out(&mut f), [Out::Request(0)]);
    let items = square();
    for (k, i) in items.iter().enumerate() {
        f.on_message(0.1, GCS, &item(i.clone()), &home);
        let want = if k < 3 {
            Out::Request(k as u16 + 1)
        } else {
            Out::Ack(MavMissionResult::MAV_MISSION_ACCEPTED)
        };
        assert_eq!(out(&mut f), [want]);
    }
    assert_eq!(f.stored(FENCE).len(), 4);
    let p = &f.polygons()[0];
    for (got, want) in p.iter().zip(SQUARE) {
        assert!((got[0] - want[0]).abs() < 0.02 && (got[1] - want[1]).abs() < 0.02);
    }
    // Not on until enabled with the polygon bit.
    assert!(!f.active());
    f.params[0] = 1.0;
    assert!(f.active(), "FENCE_TYPE 6 has the polygon bit");
    f.params[1] = 2.0;
    assert!(!f.active());
}

#[test]
fn bad_items_and_sequences_are_answered_as_ardupilot_does() {
    let home = Home::SITL;
    // Another seq than the one asked: INVALID_SEQUENCE, and the upload goes on.
    let mut f = StockFence::new();
    f.on_message(0.0, GCS, &count(4, FENCE), &home);
    out(&mut f);
    f.on_message(0.1, GCS, &item(square()[1].clone()), &home);
    assert_eq!(
        out(&mut f),
        [Out::Ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)]
    );
    f.on_message(0.2, GCS, &item(square()[0].clone()), &home);
    assert_eq!(out(&mut f), [Out::Request(1)]);
    // Another sender meanwhile: DENIED, both for a count and an item.
    let other = Peer {
        system: 245,
        component: 190,
    };
    f.on_message(0.3, other, &count(4, FENCE), &home);
    f.take_out();
    f.on_message(0.3, other, &item(square()[1].clone()), &home);
    f.take_out();
    assert_eq!(f.counters.refused, 3);
    // An item when nothing is being received: ERROR.
    let mut f = StockFence::new();
    f.on_message(0.0, GCS, &item(square()[0].clone()), &home);
    assert_eq!(out(&mut f), [Out::Ack(MavMissionResult::MAV_MISSION_ERROR)]);
    // A frame that is not global, param1 out of range, a command it does not keep: the
    // upload ends there.
    let mut local = square();
    local[2].frame = MavFrame::MAV_FRAME_LOCAL_NED;
    let mut big = square();
    big[0].param1 = 300.0;
    let mut nan = square();
    nan[1].param1 = f32::NAN;
    let mut circle = square();
    circle[0].command = MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION;
    for (items, want) in [
        (local, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME),
        (big, MavMissionResult::MAV_MISSION_INVALID_PARAM1),
        (nan, MavMissionResult::MAV_MISSION_INVALID_PARAM1),
        (circle, MavMissionResult::MAV_MISSION_UNSUPPORTED),
    ] {
        let mut f = StockFence::new();
        assert_eq!(upload(&mut f, &items).last(), Some(&Out::Ack(want)));
        assert!(f.stored(FENCE).is_empty() && f.polygons().is_empty());
        // Ended: a further item is an ERROR.
        f.on_message(1.0, GCS, &item(square()[3].clone()), &home);
        assert_eq!(out(&mut f), [Out::Ack(MavMissionResult::MAV_MISSION_ERROR)]);
    }
    // Counts that disagree with the polygon, or a polygon of two: ERROR at the end, nothing
    // stored.
    let mut short: Vec<_> = square();
    short[3].param1 = 3.0;
    let two: Vec<_> = (0..2).map(|i| vertex(i, 2.0, SQUARE[i as usize])).collect();
    let cut: Vec<_> = square()[..3].to_vec();
    for items in [short, two, cut] {
        let mut f = StockFence::new();
        assert_eq!(
            upload(&mut f, &items).last(),
            Some(&Out::Ack(MavMissionResult::MAV_MISSION_ERROR))
        );
        assert!(f.polygons().is_empty());
    }
    // Too many items: NO_SPACE; a type it does not keep: UNSUPPORTED.
    let mut f = StockFence::new();
    f.on_message(0.0, GCS, &count(FENCE_MAX_ITEMS + 1, FENCE), &home);
    assert_eq!(
        out(&mut f),
        [Out::Ack(MavMissionResult::MAV_MISSION_NO_SPACE)]
    );
    f.on_message(
        0.0,
        GCS,
        &count(1, MavMissionType::MAV_MISSION_TYPE_ALL),
        &home,
    );
    assert_eq!(
        out(&mut f),
        [Out::Ack(MavMissionResult::MAV_MISSION_UNSUPPORTED)]
    );
}

#[test]
fn an_unanswered_request_is_sent_again_and_a_silent_upload_given_up() {
    let home = Home::SITL;
    let mut f = StockFence::new();
    f.on_message(0.0, GCS, &count(4, FENCE), &home);
    out(&mut f);
    f.poll(0.5);
    assert!(out(&mut f).is_empty());
    f.poll(1.01);
    assert_eq!(out(&mut f), [Out::Request(0)]);
    f.poll(8.01);
    assert_eq!(
        out(&mut f).last(),
        Some(&Out::Ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED))
    );
    assert_eq!(f.take_texts()[0].1, "Fence upload timeout");
    assert_eq!(f.counters.timed_out, 1);
    // A count of 0 clears at once.
    f.on_message(9.0, GCS, &count(0, FENCE), &home);
    assert_eq!(
        out(&mut f),
        [Out::Ack(MavMissionResult::MAV_MISSION_ACCEPTED)]
    );
}

#[test]
fn the_speed_towards_an_edge_is_cut_to_stop_at_the_margin() {
    let mut f = StockFence::new();
    upload(&mut f, &square());
    f.params[0] = 1.0;
    f.params[3] = 1.0;
    let accel = 0.5;
    // Far from every edge: nothing binds below 3 m/s.
    let l = f.limits([0.0, 0.0]).unwrap();
    assert!((l.adjust_speed(0.0, 1.0, accel) - 1.0).abs() < 1e-12);
    // 3 m from the north edge (2 m to its margin), heading north at 3 m/s: sqrt(2 a d).
    let l = f.limits([7.0, 0.0]).unwrap();
    let v = l.adjust_speed(0.0, 3.0, accel);
    // (The vertices went through 1e-7 degrees and back: millimetres.)
    assert!((v - (2.0f64 * accel * 2.0).sqrt()).abs() < 5e-3, "{v}");
    // Heading south (away from it), or backwards towards it.
    assert!((l.adjust_speed(std::f64::consts::PI, 3.0, accel) - 3.0).abs() < 1e-9);
    let back = l.adjust_speed(std::f64::consts::PI, -3.0, accel);
    assert!(
        (back + (2.0f64 * accel * 2.0).sqrt()).abs() < 5e-3,
        "{back}"
    );
    // At the margin: nothing towards it, what is along it stays (the speed its length).
    let l = f.limits([9.05, 0.0]).unwrap();
    assert!(
        l.adjust_speed(0.0, 1.0, accel).abs() < 1e-9,
        "{:?}",
        l.edges()
    );
    let along = l.adjust_speed(std::f64::consts::FRAC_PI_4, 1.0, accel);
    assert!(
        (along - std::f64::consts::FRAC_1_SQRT_2).abs() < 5e-3,
        "{along}"
    );
    // Outside: nothing limited, and the breach acts once (FENCE_ACTION not 0).
    assert!(f.limits([11.0, 0.0]).is_none());
    assert!(f.breach([11.0, 0.0]));
    assert!(!f.breach([11.5, 0.0]));
    assert!(!f.breach([0.0, 0.0]));
    f.params[2] = 0.0;
    assert!(!f.breach([11.0, 0.0]), "report only");
    assert_eq!(f.counters.breaches, 2);
}
