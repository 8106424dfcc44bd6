//! `--sample N`: a stratified, seed-deterministic subset of instances. Strata are
//! (suite, family, difficulty); picks go round-robin over families first, then over each family's
//! strata, so a sample of 7 holds one instance of every family and a larger one spreads over suites
//! and difficulty levels before it repeats a cell.

use std::collections::BTreeMap;

use super::{Family, Rng};

/// What a candidate is stratified by.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stratum {
    pub family: Option<Family>,
    pub suite: String,
    pub difficulty: Option<u8>,
}

/// Indices (into `strata`) of the sampled candidates, in ascending order.
pub fn stratified(strata: &[Stratum], n: usize, seed: u64) -> Vec<usize> {
    let mut rng = Rng::new(seed ^ 0x5A4D_504C_4521_u64);
    // family -> its strata (each a shuffled queue of candidate indices), strata in shuffled order
    let mut by_family: BTreeMap<Option<Family>, Vec<Vec<usize>>> = BTreeMap::new();
    let mut cells: BTreeMap<&Stratum, Vec<usize>> = BTreeMap::new();
    for (i, s) in strata.iter().enumerate() {
        cells.entry(s).or_default().push(i);
    }
    for (s, mut members) in cells {
        rng.shuffle(&mut members);
        members.reverse(); // popped from the back
        by_family.entry(s.family).or_default().push(members);
    }
    for cells in by_family.values_mut() {
        rng.shuffle(cells);
    }
    let mut cursor: BTreeMap<Option<Family>, usize> = BTreeMap::new();
    let mut picked = Vec::new();
    while picked.len() < n {
        let before = picked.len();
        for (family, cells) in by_family.iter_mut() {
            if picked.len() == n {
                break;
            }
            let c = cursor.entry(*family).or_default();
            // the next non-empty stratum of this family, cycling
            let len = cells.len();
            for _ in 0..len {
                let cell = &mut cells[*c % len];
                *c += 1;
                if let Some(i) = cell.pop() {
                    picked.push(i);
                    break;
                }
            }
        }
        if picked.len() == before {
            break; // everything taken
        }
    }
    picked.sort_unstable();
    picked
}

#[cfg(test)]
mod tests {
    use super::*;

    fn population() -> Vec<Stratum> {
        let mut v = Vec::new();
        for suite in ["libero_spatial", "libero_goal"] {
            for f in Family::LIBERO_PLUS {
                for d in 1..=5u8 {
                    for _ in 0..(3 + d as usize) {
                        v.push(Stratum { family: Some(f), suite: suite.into(), difficulty: Some(d) });
                    }
                }
            }
        }
        v
    }

    #[test]
    fn seven_covers_every_family() {
        let pop = population();
        let s = stratified(&pop, 7, 1);
        let mut fams: Vec<Family> = s.iter().map(|&i| pop[i].family.unwrap()).collect();
        fams.sort();
        assert_eq!(fams, Family::LIBERO_PLUS.to_vec());
    }

    #[test]
    fn reproducible_and_seed_dependent() {
        let pop = population();
        assert_eq!(stratified(&pop, 40, 3), stratified(&pop, 40, 3));
        assert_ne!(stratified(&pop, 40, 3), stratified(&pop, 40, 4));
    }

    #[test]
    fn spreads_over_cells_before_repeating() {
        let pop = population();
        // 7 families x 2 suites x 5 levels = 70 cells: a sample of 70 fills each exactly once.
        let s = stratified(&pop, 70, 9);
        let mut cells: Vec<&Stratum> = s.iter().map(|&i| &pop[i]).collect();
        cells.sort();
        cells.dedup();
        assert_eq!(cells.len(), 70);
    }

    #[test]
    fn asking_for_more_than_exists_takes_everything_once() {
        let pop = population();
        let s = stratified(&pop, pop.len() + 10, 0);
        assert_eq!(s, (0..pop.len()).collect::<Vec<_>>());
    }
}
