//! The direction majority vote (paper, appendix B step 3): i* = mode of the three votes; no
//! majority, or a majority of -1, discards the selection and the trial is skipped.

use dataflow_api::messages::vlm::DirectionOutcome;

/// The vote's result: the outcome and, with a majority, the arrow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VoteResult {
    pub outcome: DirectionOutcome,
    pub arrow: Option<u32>,
}

/// Majority of the votes (each 1-12, -1, or `None` for a vote whose query failed). A majority
/// is strictly more than half of the votes cast *or failed*: with 3 votes, 2 must agree, so a
/// failed vote counts against every answer rather than shrinking the electorate.
pub fn majority(votes: &[Option<i32>]) -> VoteResult {
    let need = votes.len() / 2 + 1;
    let mut best: Option<(i32, usize)> = None;
    for v in votes.iter().flatten() {
        let count = votes.iter().filter(|w| **w == Some(*v)).count();
        if count >= need && best.is_none_or(|(_, c)| count > c) {
            best = Some((*v, count));
        }
    }
    match best {
        Some((-1, _)) => VoteResult { outcome: DirectionOutcome::Uncertain, arrow: None },
        Some((v, _)) if v >= 1 => VoteResult { outcome: DirectionOutcome::Majority, arrow: Some(v as u32) },
        // Validated answers are 1-12 or -1; anything else cannot be a direction.
        Some(_) | None => VoteResult { outcome: DirectionOutcome::NoMajority, arrow: None },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DirectionOutcome::*;

    type Case<'a> = (&'a [Option<i32>], DirectionOutcome, Option<u32>);

    #[test]
    fn table() {
        let cases: &[Case] = &[
            (&[Some(4), Some(4), Some(4)], Majority, Some(4)), // unanimity
            (&[Some(4), Some(5), Some(4)], Majority, Some(4)), // 2-1
            (&[Some(5), Some(4), Some(4)], Majority, Some(4)), // 2-1, order does not matter
            (&[Some(1), Some(2), Some(3)], NoMajority, None),  // all different
            (&[Some(-1), Some(-1), Some(3)], Uncertain, None), // majority says "uncertain"
            (&[Some(-1), Some(-1), Some(-1)], Uncertain, None),
            (&[Some(7), Some(7), Some(-1)], Majority, Some(7)), // one -1 is outvoted
            (&[Some(7), Some(-1), Some(2)], NoMajority, None),  // -1 and two different arrows
            (&[Some(7), None, Some(7)], Majority, Some(7)),     // one failed vote, 2 agree
            (&[Some(7), None, None], NoMajority, None),         // two failed votes
            (&[None, None, None], NoMajority, None),
            (&[], NoMajority, None),
        ];
        for (votes, outcome, arrow) in cases {
            assert_eq!(majority(votes), VoteResult { outcome: *outcome, arrow: *arrow }, "{votes:?}");
        }
    }
}
