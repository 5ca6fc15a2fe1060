# é
mission: {name: x}
