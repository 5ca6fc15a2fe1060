mission: [unclosed
