//! The stage graph: one edge publisher → consumer per connected input that is
//! not a declared feedback input. Cycle detection (a cycle is only allowed
//! through a feedback input, which has no edge here) and the start order.

/// A cycle found by [`find_cycle`]: the stages on it, first = last, and the
/// index of the edge that closes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cycle {
    pub path: Vec<usize>,
    pub closing_edge: usize,
}

/// The first cycle of the directed graph on `n` nodes with `edges`
/// (from, to), in a depth-first search from node 0 upwards.
pub fn find_cycle(n: usize, edges: &[(usize, usize)]) -> Option<Cycle> {
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for (e, &(from, to)) in edges.iter().enumerate() {
        adj[from].push((to, e));
    }
    // 0 = unvisited, 1 = on the stack, 2 = done
    let mut colour = vec![0u8; n];
    let mut parent: Vec<Option<usize>> = vec![None; n];
    for start in 0..n {
        if colour[start] != 0 {
            continue;
        }
        let mut stack = vec![(start, 0usize)];
        colour[start] = 1;
        while let Some(&mut (u, ref mut next)) = stack.last_mut() {
            let Some(&(v, e)) = adj[u].get(*next) else {
                colour[u] = 2;
                stack.pop();
                continue;
            };
            *next += 1;
            if colour[v] == 1 {
                return Some(Cycle {
                    path: cycle_path(&parent, u, v),
                    closing_edge: e,
                });
            }
            if colour[v] == 0 {
                colour[v] = 1;
                parent[v] = Some(u);
                stack.push((v, 0));
            }
        }
    }
    None
}

/// v -> ... -> u -> v along the DFS parents.
fn cycle_path(parent: &[Option<usize>], u: usize, v: usize) -> Vec<usize> {
    let mut chain = Vec::new();
    let mut w = u;
    while w != v {
        chain.push(w);
        w = parent[w].unwrap_or(v);
    }
    chain.reverse();
    let mut path = vec![v];
    path.extend(chain);
    path.push(v);
    path
}

/// Node indices sorted by decreasing depth (longest path from a source), ties
/// by index: sinks first, sources last. `edges` must form no cycle.
pub fn start_order(n: usize, edges: &[(usize, usize)]) -> Vec<usize> {
    let mut depth = vec![0usize; n];
    for _ in 0..n {
        for &(from, to) in edges {
            let d = depth[from] + 1;
            if d > depth[to] {
                depth[to] = d;
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(depth[i]), i));
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_detects_cycles() {
        // 0 -> 1 -> 2 -> 1
        let c = find_cycle(3, &[(0, 1), (1, 2), (2, 1)]).unwrap();
        assert_eq!(c.path, vec![1, 2, 1]);
        assert_eq!(c.closing_edge, 2);
        // a self loop
        let c = find_cycle(2, &[(0, 1), (1, 1)]).unwrap();
        assert_eq!(c.path, vec![1, 1]);
    }

    #[test]
    fn a_dag_with_a_diamond_has_no_cycle() {
        assert_eq!(find_cycle(4, &[(0, 1), (0, 2), (1, 3), (2, 3)]), None);
        assert_eq!(find_cycle(3, &[]), None);
    }

    #[test]
    fn start_order_puts_sinks_first_and_sources_last() {
        // 0 -> 1 -> 2, 0 -> 2, 3 alone
        assert_eq!(start_order(4, &[(0, 1), (1, 2), (0, 2)]), vec![2, 1, 0, 3]);
    }
}
