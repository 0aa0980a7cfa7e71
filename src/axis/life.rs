//! Where one axis of the cycle is in its life: the one state [`Life`] per axis, and its
//! transitions, written in one place ([`Life::next`]).
//!
//! The state says at once whether the drive is being enabled, the loop is closed (and which
//! recorded move runs), the axis is braked before it is disabled (and why), or it is in Fault
//! (and with which fault, the first). So a combination the cycle must not reach — a brake in
//! Fault, a recorded move after a peer's fault, a second fault overwriting the first — cannot be
//! written down. What the drive's core knows (its CiA 402 state, its latched fault) and what the
//! servo knows (its reference: holding, moving, stopping) stay theirs; the cycle hands their
//! findings in as [`Event`]s.
//!
//! Pure: no bus, no servo, no telemetry, no allocation. The cycle ([`super::cycle`]) acts on what
//! a transition gives back (the recorded move it ended) and on the states it left and entered.

use crate::servo::{FaultKind, ServoRefusal};

/// A recorded move of an axis in progress: its id, the samples it has had, and how many its
/// record wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Recording {
    /// The move's id (never 0).
    pub id: u64,
    /// Samples of the move so far.
    pub samples: u64,
    /// Samples its record wants before the move may complete.
    pub wanted: u64,
}

/// Why an axis is braked before it is disabled, as the brake began.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Cause {
    /// The loop shuts down.
    Shutdown,
    /// Axis `0` faulted and the policy stops every axis.
    Peer(u8),
    /// The axis crossed a soft travel limit (limit, position where it was found beyond it), rad.
    Travel {
        /// The limit crossed, rad.
        limit: f64,
        /// Where the axis was found beyond it, rad.
        position: f64,
    },
}

/// A brake in progress: its cause, with what the cause keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Brake {
    /// The loop shuts down; the recorded move goes on until the shutdown ends it.
    Shutdown {
        /// The move being recorded when the brake began.
        recording: Option<Recording>,
    },
    /// Axis `0` faulted and the policy stops every axis: once braked, this axis faults with
    /// [`FaultKind::PeerFault`].
    Peer(u8),
    /// A soft travel limit was crossed: once braked, the axis faults with
    /// [`FaultKind::SoftLimit`].
    Travel {
        /// The limit crossed, rad.
        limit: f64,
        /// Where the axis was found beyond it, rad.
        position: f64,
    },
}

impl Brake {
    /// The fault the axis takes once this brake has ended, if it takes one (a shutdown's does
    /// not: the shutdown disables every drive).
    pub fn fault(&self) -> Option<FaultKind> {
        match *self {
            Brake::Shutdown { .. } => None,
            Brake::Peer(axis) => Some(FaultKind::PeerFault { axis }),
            Brake::Travel { limit, position } => Some(FaultKind::SoftLimit { limit, position }),
        }
    }
}

/// Where an axis is in its life.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Life {
    /// Stepping the drive to Operation enabled.
    Enabling,
    /// Closing the loop; the recorded move in progress, if any.
    Running {
        /// The move being recorded.
        recording: Option<Recording>,
    },
    /// Closing the loop with the servo's reference braked to a stop, the cycles spent so far;
    /// then faulted or shut down.
    Braking {
        /// Why, with what the cause keeps.
        brake: Brake,
        /// Cycles spent braking so far.
        cycles: u64,
    },
    /// In Fault: torque 0, drive disabled, until a fault reset. The first fault is kept.
    Faulted {
        /// The fault that put the axis here.
        fault: FaultKind,
    },
    /// Fault reset edges until the drive leaves Fault.
    Resetting,
}

/// What happens to an axis, as the cycle finds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Event {
    /// A fault of this axis (its drive, its servo, the loop's overruns, a peer's fault under
    /// the stop-all policy, the end of a brake that faults).
    Fault(FaultKind),
    /// The drive reached Operation enabled.
    DriveEnabled,
    /// The services asked for a fault reset (the drive is sent its reset edge).
    FaultReset,
    /// The drive left Fault and was handed the enable sequence again.
    DriveReset,
    /// Brake the axis before disabling it.
    Brake(Cause),
    /// One more cycle of braking.
    BrakeCycle,
    /// A recorded move began (any recorded move before it ends, stopped).
    MoveBegun {
        /// The move's id (0: a move not recorded, as the samples' `move_id` 0 means none).
        id: u64,
        /// Samples its record wants.
        wanted: u64,
    },
    /// The current recorded move had one more sample.
    MoveSample,
    /// The current recorded move ended.
    MoveEnded,
}

impl Life {
    /// The life after `event`, and the recorded move the transition ended (for the cycle to
    /// report how it ended). An event that does not apply to the state leaves it as it is: a
    /// fault while in Fault keeps the first, a brake of an axis not running (or braked already)
    /// changes nothing, a fault reset of an axis not in Fault is nothing to do.
    pub fn next(self, event: Event) -> (Life, Option<Recording>) {
        use Life::*;
        match (self, event) {
            (Faulted { .. }, Event::Fault(_)) => (self, None),
            (_, Event::Fault(fault)) => (Faulted { fault }, self.recording()),
            (Enabling, Event::DriveEnabled) => (Running { recording: None }, None),
            (Faulted { .. }, Event::FaultReset) => (Resetting, None),
            (Resetting, Event::DriveReset) => (Enabling, None),
            (Running { recording }, Event::Brake(cause)) => {
                let (brake, ended) = match cause {
                    Cause::Shutdown => (Brake::Shutdown { recording }, None),
                    Cause::Peer(a) => (Brake::Peer(a), recording),
                    Cause::Travel { limit, position } => {
                        (Brake::Travel { limit, position }, recording)
                    }
                };
                (Braking { brake, cycles: 0 }, ended)
            }
            (Braking { brake, cycles }, Event::BrakeCycle) => (
                Braking {
                    brake,
                    cycles: cycles + 1,
                },
                None,
            ),
            (Running { recording }, Event::MoveBegun { id, wanted }) => (
                Running {
                    recording: (id != 0).then_some(Recording {
                        id,
                        samples: 0,
                        wanted,
                    }),
                },
                recording,
            ),
            (Running { recording: Some(r) }, Event::MoveSample) => (
                Running {
                    recording: Some(Recording {
                        samples: r.samples + 1,
                        ..r
                    }),
                },
                None,
            ),
            (Running { recording }, Event::MoveEnded) => (Running { recording: None }, recording),
            (
                Braking {
                    brake: Brake::Shutdown { recording },
                    cycles,
                },
                Event::MoveEnded,
            ) => (
                Braking {
                    brake: Brake::Shutdown { recording: None },
                    cycles,
                },
                recording,
            ),
            _ => (self, None),
        }
    }

    /// The recorded move in progress, if any.
    pub fn recording(&self) -> Option<Recording> {
        match *self {
            Life::Running { recording }
            | Life::Braking {
                brake: Brake::Shutdown { recording },
                ..
            } => recording,
            _ => None,
        }
    }

    /// The id of the recorded move in progress, 0 without one (as the samples carry it).
    pub fn move_id(&self) -> u64 {
        self.recording().map_or(0, |r| r.id)
    }

    /// Is the loop closed (running, braked or not)? Only then does the axis get torque.
    pub fn closed_loop(&self) -> bool {
        matches!(self, Life::Running { .. } | Life::Braking { .. })
    }

    /// Why a move (or a zero) cannot begin in this state while the loop `shutting_down` or
    /// not, if it cannot.
    pub fn refusal(&self, shutting_down: bool) -> Option<ServoRefusal> {
        match *self {
            Life::Faulted { fault } => Some(ServoRefusal::InFault(fault)),
            Life::Braking { brake, .. } => match brake.fault() {
                Some(f) => Some(ServoRefusal::InFault(f)),
                None => Some(ServoRefusal::NotRunning),
            },
            Life::Running { .. } if !shutting_down => None,
            _ => Some(ServoRefusal::NotRunning),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRAVEL: Cause = Cause::Travel {
        limit: 1.0,
        position: 1.002,
    };

    fn rec(id: u64, samples: u64, wanted: u64) -> Recording {
        Recording {
            id,
            samples,
            wanted,
        }
    }

    fn running_with(id: u64) -> Life {
        Life::Running {
            recording: Some(rec(id, 0, 10)),
        }
    }

    /// Every state the life can be in, with a recorded move where one can be.
    fn every_state() -> Vec<Life> {
        vec![
            Life::Enabling,
            Life::Running { recording: None },
            running_with(7),
            Life::Braking {
                brake: Brake::Shutdown {
                    recording: Some(rec(7, 3, 10)),
                },
                cycles: 2,
            },
            Life::Braking {
                brake: Brake::Peer(1),
                cycles: 2,
            },
            Life::Braking {
                brake: Brake::Travel {
                    limit: 1.0,
                    position: 1.002,
                },
                cycles: 2,
            },
            Life::Faulted {
                fault: FaultKind::FollowingError,
            },
            Life::Resetting,
        ]
    }

    #[test]
    fn the_first_fault_is_kept_while_faulted() {
        let faulted = Life::Faulted {
            fault: FaultKind::EncoderJump,
        };
        let (life, ended) = faulted.next(Event::Fault(FaultKind::PeerFault { axis: 2 }));
        assert_eq!(life, faulted);
        assert_eq!(ended, None);
    }

    #[test]
    fn a_fault_while_braking_faults_with_its_own_kind_and_ends_a_shutdown_recording() {
        let braking = Life::Braking {
            brake: Brake::Shutdown {
                recording: Some(rec(4, 9, 20)),
            },
            cycles: 5,
        };
        let (life, ended) = braking.next(Event::Fault(FaultKind::FollowingError));
        assert_eq!(
            life,
            Life::Faulted {
                fault: FaultKind::FollowingError
            }
        );
        assert_eq!(ended, Some(rec(4, 9, 20)));
        // A peer's brake ended its move when it began: nothing left to end.
        let peer = Life::Braking {
            brake: Brake::Peer(0),
            cycles: 1,
        };
        let (life, ended) = peer.next(Event::Fault(FaultKind::HeartbeatLost));
        assert_eq!(
            life,
            Life::Faulted {
                fault: FaultKind::HeartbeatLost
            }
        );
        assert_eq!(ended, None);
    }

    #[test]
    fn a_fault_from_every_state_but_fault_enters_fault_with_that_fault() {
        let f = FaultKind::Overruns;
        for s in every_state() {
            let (life, ended) = s.next(Event::Fault(f));
            match s {
                Life::Faulted { .. } => assert_eq!(life, s, "{s:?}"),
                _ => assert_eq!(life, Life::Faulted { fault: f }, "{s:?}"),
            }
            assert_eq!(ended, s.recording().filter(|_| s != life), "{s:?}");
        }
    }

    #[test]
    fn a_peer_fault_brakes_a_moving_axis_and_ends_its_move() {
        let (life, ended) = running_with(3).next(Event::Brake(Cause::Peer(1)));
        assert_eq!(
            life,
            Life::Braking {
                brake: Brake::Peer(1),
                cycles: 0
            }
        );
        assert_eq!(ended, Some(rec(3, 0, 10)));
        assert_eq!(life.move_id(), 0);
        assert_eq!(
            life.refusal(false),
            Some(ServoRefusal::InFault(FaultKind::PeerFault { axis: 1 }))
        );
    }

    #[test]
    fn a_travel_crossing_brakes_and_refuses_moves_with_the_soft_limit_fault() {
        let (life, ended) = running_with(5).next(Event::Brake(TRAVEL));
        assert_eq!(ended, Some(rec(5, 0, 10)));
        let Life::Braking { brake, .. } = life else {
            panic!("{life:?}")
        };
        let soft = FaultKind::SoftLimit {
            limit: 1.0,
            position: 1.002,
        };
        assert_eq!(brake.fault(), Some(soft));
        assert_eq!(life.refusal(false), Some(ServoRefusal::InFault(soft)));
    }

    #[test]
    fn shutdown_brakes_only_a_running_axis_and_keeps_its_recorded_move() {
        for s in every_state() {
            let (life, ended) = s.next(Event::Brake(Cause::Shutdown));
            assert_eq!(ended, None, "{s:?}");
            match s {
                Life::Running { recording } => {
                    assert_eq!(
                        life,
                        Life::Braking {
                            brake: Brake::Shutdown { recording },
                            cycles: 0
                        }
                    );
                    assert_eq!(life.recording(), recording);
                    assert_eq!(life.refusal(false), Some(ServoRefusal::NotRunning));
                }
                // Enabling, resetting, faulted or braked already: the shutdown waits for them
                // (an axis already braked keeps its cause and its count).
                _ => assert_eq!(life, s, "{s:?}"),
            }
        }
    }

    #[test]
    fn a_second_brake_keeps_the_first_cause_and_its_count() {
        let braking = Life::Braking {
            brake: Brake::Travel {
                limit: -1.0,
                position: -1.01,
            },
            cycles: 12,
        };
        assert_eq!(braking.next(Event::Brake(Cause::Peer(0))), (braking, None));
        assert_eq!(braking.next(Event::Brake(Cause::Shutdown)), (braking, None));
    }

    #[test]
    fn braking_counts_its_cycles() {
        let mut life = Life::Braking {
            brake: Brake::Peer(2),
            cycles: 0,
        };
        for _ in 0..3 {
            life = life.next(Event::BrakeCycle).0;
        }
        assert_eq!(
            life,
            Life::Braking {
                brake: Brake::Peer(2),
                cycles: 3
            }
        );
        // Outside a brake there is nothing to count.
        let running = Life::Running { recording: None };
        assert_eq!(running.next(Event::BrakeCycle), (running, None));
    }

    #[test]
    fn the_life_of_an_axis_from_enabling_through_fault_and_reset_back_to_running() {
        let life = Life::Enabling;
        assert_eq!(life.refusal(false), Some(ServoRefusal::NotRunning));
        let (life, _) = life.next(Event::DriveEnabled);
        assert_eq!(life, Life::Running { recording: None });
        assert_eq!(life.refusal(false), None);
        assert_eq!(life.refusal(true), Some(ServoRefusal::NotRunning));
        let (life, _) = life.next(Event::Fault(FaultKind::HeartbeatLost));
        assert_eq!(
            life.refusal(false),
            Some(ServoRefusal::InFault(FaultKind::HeartbeatLost))
        );
        assert!(!life.closed_loop());
        let (life, _) = life.next(Event::FaultReset);
        assert_eq!(life, Life::Resetting);
        // The drive is not enabled from Resetting directly: it must leave Fault first.
        assert_eq!(life.next(Event::DriveEnabled).0, Life::Resetting);
        let (life, _) = life.next(Event::DriveReset);
        assert_eq!(life, Life::Enabling);
        assert_eq!(
            life.next(Event::DriveEnabled).0,
            Life::Running { recording: None }
        );
    }

    #[test]
    fn a_fault_reset_is_nothing_to_do_unless_faulted() {
        for s in every_state() {
            let (life, _) = s.next(Event::FaultReset);
            match s {
                Life::Faulted { .. } => assert_eq!(life, Life::Resetting),
                _ => assert_eq!(life, s, "{s:?}"),
            }
        }
    }

    #[test]
    fn a_new_move_ends_the_one_recorded_before_it_and_counts_its_own_samples() {
        let (life, ended) = running_with(1).next(Event::MoveBegun { id: 2, wanted: 2 });
        assert_eq!(ended, Some(rec(1, 0, 10)));
        let (life, _) = life.next(Event::MoveSample);
        let (life, _) = life.next(Event::MoveSample);
        assert_eq!(life.recording(), Some(rec(2, 2, 2)));
        assert_eq!(life.move_id(), 2);
        let (life, ended) = life.next(Event::MoveEnded);
        assert_eq!(ended, Some(rec(2, 2, 2)));
        assert_eq!(life, Life::Running { recording: None });
        // No move begins but in a running axis.
        for s in every_state() {
            if !matches!(s, Life::Running { .. }) {
                assert_eq!(s.next(Event::MoveBegun { id: 9, wanted: 0 }), (s, None));
            }
        }
    }

    #[test]
    fn a_move_of_id_0_is_not_recorded_and_ends_the_one_before_it() {
        let (life, ended) = running_with(6).next(Event::MoveBegun { id: 0, wanted: 5 });
        assert_eq!(ended, Some(rec(6, 0, 10)));
        assert_eq!(life, Life::Running { recording: None });
        assert_eq!(life.move_id(), 0);
    }

    #[test]
    fn the_shutdown_ends_the_move_it_kept() {
        let braking = Life::Braking {
            brake: Brake::Shutdown {
                recording: Some(rec(8, 40, 10)),
            },
            cycles: 6,
        };
        let (life, ended) = braking.next(Event::MoveEnded);
        assert_eq!(ended, Some(rec(8, 40, 10)));
        assert_eq!(
            life,
            Life::Braking {
                brake: Brake::Shutdown { recording: None },
                cycles: 6
            }
        );
    }
}
