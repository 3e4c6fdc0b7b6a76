//! The paper's significance tests (Mann-Whitney U, Kruskal-Wallis, Dunn with Holm), rank correlation, and the comparison tables and box plots of an evaluation
