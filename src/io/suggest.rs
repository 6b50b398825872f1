//! "Did you mean …?" for unknown names: config keys, pipeline keys, stage
//! settings and stage kinds all take their hint from here.

/// The candidate nearest to `word`, if it looks like a typo of it: an edit
/// distance (a swap of neighbours counting as one edit) of at most a third of
/// the word's length, at least 1 and at most 3, and less than the length.
pub fn did_you_mean<'a>(
    word: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<&'a str> {
    let len = word.chars().count();
    let limit = (len / 3).clamp(1, 3);
    candidates
        .into_iter()
        .map(|c| (edit_distance(word, c), c))
        .filter(|&(d, _)| d <= limit && d < len)
        .min_by_key(|&(d, _)| d)
        .map(|(_, c)| c)
}

/// Optimal-string-alignment distance (Levenshtein plus adjacent swaps).
fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b): (Vec<char>, Vec<char>) = (a.chars().collect(), b.chars().collect());
    let mut d = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for (i, row) in d.iter_mut().enumerate() {
        row[0] = i;
    }
    for j in 0..=b.len() {
        d[0][j] = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut v = (d[i - 1][j] + 1)
                .min(d[i][j - 1] + 1)
                .min(d[i - 1][j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                v = v.min(d[i - 2][j - 2] + 1);
            }
            d[i][j] = v;
        }
    }
    d[a.len()][b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_count_a_swap_as_one_edit() {
        assert_eq!(edit_distance("nhcsdt", "nhcstd"), 1);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("abc", "abc"), 0);
    }

    #[test]
    fn typos_are_matched_to_the_nearest_name_and_strangers_to_none() {
        let names = ["nhcstd", "smoother", "nhcrate", "count", "seed", "buffer"];
        assert_eq!(did_you_mean("nhcsdt", names), Some("nhcstd"));
        assert_eq!(did_you_mean("smoothr", names), Some("smoother"));
        assert_eq!(did_you_mean("nhcrat", names), Some("nhcrate"));
        assert_eq!(did_you_mean("cuont", names), Some("count"));
        assert_eq!(did_you_mean("sed", names), Some("seed"));
        assert_eq!(did_you_mean("walk", names), None);
        assert_eq!(did_you_mean("x", ["y"]), None);
    }
}
