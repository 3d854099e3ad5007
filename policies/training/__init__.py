"""Training infrastructure shared by the teacher's and the students' training scripts (work in progress)."""
