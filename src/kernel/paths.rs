//! Hop-count shortest paths by breadth-first search.

use super::KernelGraph;

/// Marks an unreachable node in a distance row.
pub const UNREACHABLE: u32 = u32::MAX;

/// Reusable BFS buffers, so that all-pairs distances allocate once per graph.
#[derive(Debug, Default)]
pub struct Bfs {
    dist: Vec<u32>,
    queue: Vec<usize>,
}

impl Bfs {
    /// Hop distances from `source` to every node (`UNREACHABLE` where there is no path).
    pub fn run(&mut self, g: &KernelGraph, source: usize) -> &[u32] {
        self.dist.clear();
        self.dist.resize(g.len(), UNREACHABLE);
        // Each node is pushed at most once, so a Vec with a read cursor is the FIFO.
        self.queue.clear();
        self.dist[source] = 0;
        self.queue.push(source);
        let mut head = 0;
        while let Some(&u) = self.queue.get(head) {
            head += 1;
            let next = self.dist[u] + 1;
            for &v in g.out(u) {
                if self.dist[v] == UNREACHABLE {
                    self.dist[v] = next;
                    self.queue.push(v);
                }
            }
        }
        &self.dist
    }
}

/// Calls `f(u, v, d)` for every ordered pair `u != v` with finite hop distance `d >= 1`.
pub fn for_each_pair(g: &KernelGraph, mut f: impl FnMut(usize, usize, u32)) {
    let mut bfs = Bfs::default();
    for u in 0..g.len() {
        // A node without out-arcs reaches nothing: skip the BFS.
        if g.out(u).is_empty() {
            continue;
        }
        for (v, &d) in bfs.run(g, u).iter().enumerate() {
            if v != u && d != UNREACHABLE {
                f(u, v, d);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(n: usize) -> Vec<String> {
        vec!["x".to_string(); n]
    }

    #[test]
    fn path_distances() {
        let g = KernelGraph::undirected(labels(4), [(0, 1), (1, 2), (2, 3)]);
        let mut bfs = Bfs::default();
        assert_eq!(bfs.run(&g, 0), &[0, 1, 2, 3]);
        assert_eq!(bfs.run(&g, 2), &[2, 1, 0, 1]);
    }

    #[test]
    fn directed_reachability() {
        let g = KernelGraph::directed(labels(3), [(0, 1), (1, 2)]);
        let mut pairs = Vec::new();
        for_each_pair(&g, |u, v, d| pairs.push((u, v, d)));
        assert_eq!(pairs, vec![(0, 1, 1), (0, 2, 2), (1, 2, 1)]);
    }

    #[test]
    fn isolated_nodes_give_no_pairs() {
        let g = KernelGraph::undirected(labels(3), []);
        let mut count = 0;
        for_each_pair(&g, |_, _, _| count += 1);
        assert_eq!(count, 0);
    }
}
